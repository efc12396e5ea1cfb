"""Fig. 6 of Yuan et al. 2023: case C, mean absolute error against the size of the array.

    python evaluation/fig6_case_c_array.py --reuse
    OPENBLAS_NUM_THREADS=1 python evaluation/fig6_case_c_array.py --trials 20 --seed 0

The first re-draws the figure from evaluation/results/montecarlo/C/results.json; the second
runs case C again (500 static targets, URA 4 x 4 to 16 x 16) and also stores the run in
evaluation/results/paper/fig6_case_c_array/. Both write
evaluation/results/paper/fig6_case_c_array.png and fig6_case_c_array.md (the numbers drawn).
"""

from _paper import run_script

if __name__ == "__main__":
    run_script(__doc__, __file__, "C", figure="mean_abs_error.png")
