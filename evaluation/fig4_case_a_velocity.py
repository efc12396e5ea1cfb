"""Fig. 4 of Yuan et al. 2023: case A velocity errors of every trial, per method.

    python evaluation/fig4_case_a_velocity.py --reuse
    OPENBLAS_NUM_THREADS=1 python evaluation/fig4_case_a_velocity.py --trials 100 --seed 0

The first re-draws the figure from evaluation/results/montecarlo/A (results.json and
trials.json); the second runs case A again and also stores the run in
evaluation/results/paper/fig4_case_a_velocity/. Both write
evaluation/results/paper/fig4_case_a_velocity.png (vx, vy, vz error per trial [mm/s]) and
fig4_case_a_velocity.md (the run's summary).
"""

from _paper import run_script

if __name__ == "__main__":
    run_script(__doc__, __file__, "A", figure="velocity_errors.png")
