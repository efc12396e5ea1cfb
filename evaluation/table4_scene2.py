"""Table IV of Yuan et al. 2023 (scene 2, a campus road): APE and RTE of every method.

    python evaluation/table4_scene2.py --reuse
    python evaluation/table4_scene2.py --frames 400 --seed 0

The first re-renders the table from the main job's stored run
(evaluation/results/evaluate/default/results.json, made by
``radar-odom evaluate --out evaluation/results/evaluate/default --overwrite``); the second evaluates
scene2 again (400 frames, every estimator and fusion back end) and stores the run in
evaluation/results/evaluate/scene2/. Both write evaluation/results/paper/table4_scene2.md:
the Table IV layout (RTE from dead reckoning, as the paper integrates) with the paper's
numbers beside ours, then every back end's row.
"""

from _scenes import table_main

if __name__ == "__main__":
    table_main(__doc__, "scene2", "table4_scene2.md")
