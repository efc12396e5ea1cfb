"""Fig. 7 of Yuan et al. 2023: case D, mean absolute error against the number of static targets.

    python evaluation/fig7_case_d_targets.py --reuse
    OPENBLAS_NUM_THREADS=1 python evaluation/fig7_case_d_targets.py --trials 30 --seed 0

The first re-draws the figure from evaluation/results/montecarlo/D/results.json; the second
runs the sweep points of case D again (10 to 1000 targets, SNR 20 dB; the 10 000-target
point is not on the figure) and also stores the run in
evaluation/results/paper/fig7_case_d_targets/. Both write
evaluation/results/paper/fig7_case_d_targets.png and fig7_case_d_targets.md (the numbers drawn).
"""

from _paper import run_script

if __name__ == "__main__":
    run_script(__doc__, __file__, "D", figure="mean_abs_error.png")
