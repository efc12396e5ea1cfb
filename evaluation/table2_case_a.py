"""Table II of Yuan et al. 2023: case A velocity errors, our methods next to the modified DOA.

    python evaluation/table2_case_a.py --reuse
    OPENBLAS_NUM_THREADS=1 python evaluation/table2_case_a.py --trials 100 --seed 0

The first re-renders the table from evaluation/results/montecarlo/A/results.json; the
second runs case A again (50 static targets, 8 x 8 URA, SNR 20 dB) and also stores the run
in evaluation/results/paper/table2_case_a/. Both write evaluation/results/paper/table2_case_a.md:
mean absolute error; variance of vx, vy, vz beside the paper's, then the full summary.
"""

from functools import partial

from _paper import VEL, mean_var_table, run_script

if __name__ == "__main__":
    run_script(__doc__, __file__, "A", compare=partial(mean_var_table, axes=VEL))
