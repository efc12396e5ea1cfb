"""Signal processing stages: range-Doppler spectra, CFAR detection, angle estimation."""
