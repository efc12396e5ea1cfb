"""Fig. 5 of Yuan et al. 2023: case A rotation-rate errors of every trial, per method.

    python evaluation/fig5_case_a_rotation.py --reuse
    OPENBLAS_NUM_THREADS=1 python evaluation/fig5_case_a_rotation.py --trials 100 --seed 0

Writes evaluation/results/paper/fig5_case_a_rotation.png (wx, wy, wz error per trial
[rad/s]) and fig5_case_a_rotation.md, which sets the mean absolute error and variance of
the rates beside the paper's (quoted in its text for Fig. 5), then the run's summary. With
--reuse the run is the stored one (evaluation/results/montecarlo/A, results.json and
trials.json); without, case A runs again and is stored in
evaluation/results/paper/fig5_case_a_rotation/.
"""

from functools import partial

from _paper import ROT, mean_var_table, run_script

if __name__ == "__main__":
    run_script(__doc__, __file__, "A", figure="rotation_errors.png", compare=partial(mean_var_table, axes=ROT))
