"""Table III of Yuan et al. 2023: case B, velocity errors against the share of moving targets.

    python evaluation/table3_case_b.py --reuse
    OPENBLAS_NUM_THREADS=1 python evaluation/table3_case_b.py --trials 100 --seed 0

The first re-renders the table from evaluation/results/montecarlo/B/results.json; the
second runs case B again (500 targets, 10 to 60 % of them moving) and also stores the run
in evaluation/results/paper/table3_case_b/. Both write evaluation/results/paper/table3_case_b.md:
mean absolute vx, vy, vz error per moving share beside the paper's, then the full summary.
"""

from _paper import run_script, table_b

if __name__ == "__main__":
    run_script(__doc__, __file__, "B", compare=lambda result: "\n".join(table_b(result.to_json())) + "\n")
