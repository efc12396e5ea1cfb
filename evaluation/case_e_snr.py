"""Case E of Yuan et al. 2023 (no figure in the paper): mean absolute error against the SNR.

    python evaluation/case_e_snr.py --reuse
    OPENBLAS_NUM_THREADS=1 python evaluation/case_e_snr.py --trials 100 --seed 0

The first re-draws the figure from evaluation/results/montecarlo/E/results.json; the second
runs case E again (50 static targets, SNR -5 to 20 dB per ADC sample) and also stores the
run in evaluation/results/paper/case_e_snr/. Both write evaluation/results/paper/case_e_snr.png
and case_e_snr.md (the numbers drawn).
"""

from _paper import run_script

if __name__ == "__main__":
    run_script(__doc__, __file__, "E", figure="mean_abs_error.png")
