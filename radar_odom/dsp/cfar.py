"""Two-dimensional cell-averaging CFAR detection on range-Doppler power maps.

A power map holds ``|Z|^2`` of a range-Doppler spectrum (or the non-coherent sum of
``|Z|^2`` over several channels), range bins along axis 0 and unshifted Doppler bins along
axis 1, as produced from :func:`radar_odom.dsp.range_doppler.range_doppler_spectra`. Around
each cell under test a guard box is left out and the mean of the training ring beyond it
estimates the local noise power; the cell is a detection when its power exceeds that mean
times a factor chosen for the requested false-alarm probability. The Doppler axis of a DFT is
circular, so its training window wraps; the range axis never wraps, and cells near the first
and last range bins use the training cells that exist, with their own threshold factor.

References
----------
.. [1] M. A. Richards, "Fundamentals of Radar Signal Processing", 2nd ed., McGraw-Hill,
   2014, section 7.4 (cell-averaging CFAR).
"""

from __future__ import annotations

import functools

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage, special

from radar_odom.errors import ConfigError, DataFormatError

__all__ = [
    "CfarConfig",
    "Detections",
    "ca_cfar_2d",
    "os_cfar_2d",
    "os_threshold_factor",
    "cfar_threshold_factor",
    "training_statistics",
    "suppress_sidelobes",
]


def _is_int(value: object) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_probability(value: object) -> bool:
    return (
        isinstance(value, (int, float, np.integer, np.floating))
        and not isinstance(value, (bool, np.bool_))
        and 0.0 < float(value) < 1.0
    )


def _half_widths(name: str, value: object) -> tuple[int, int]:
    try:
        items = tuple(value)  # type: ignore[arg-type]
    except TypeError:
        items = ()
    if len(items) != 2 or not all(_is_int(v) and v >= 0 for v in items):
        raise ConfigError(
            f"CfarConfig.{name} must be a pair (range, doppler) of non-negative integers, got {value!r}"
        )
    return int(items[0]), int(items[1])


@dataclass(frozen=True)
class CfarConfig:
    """Window and false-alarm settings of :func:`ca_cfar_2d`.

    Instances are immutable and validated on creation: impossible settings raise
    :class:`~radar_odom.errors.ConfigError` naming the field. The full window around a cell
    spans ``2 * (guard + training) + 1`` cells along each axis.
    """

    guard_cells: tuple[int, int] = (2, 2)
    """Half-widths (range, doppler) of the guard box around the cell under test [cells];
    the guard box, cell under test included, is left out of the noise estimate."""
    training_cells: tuple[int, int] = (8, 4)
    """Half-widths (range, doppler) of the training ring beyond the guard box [cells]; at
    least one must be positive."""
    false_alarm_probability: float = 1e-5
    """Probability that a noise-only cell is declared a detection, in (0, 1)."""
    local_maxima: bool = True
    """Keep only detections that are the maximum of their 3 x 3 neighbourhood (the Doppler
    side wraps when :attr:`wrap_doppler` does), so that a target spread over a few cells is
    reported once."""
    wrap_doppler: bool = True
    """Treat the Doppler axis as circular, as it is for a DFT: training cells beyond the
    last Doppler bin are taken from the first ones. The range axis never wraps."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "guard_cells", _half_widths("guard_cells", self.guard_cells))
        training = _half_widths("training_cells", self.training_cells)
        if training == (0, 0):
            raise ConfigError(
                "CfarConfig.training_cells must have at least one positive half-width, got (0, 0)"
            )
        object.__setattr__(self, "training_cells", training)
        pfa = self.false_alarm_probability
        if not _is_probability(pfa):
            raise ConfigError(f"CfarConfig.false_alarm_probability must be in (0, 1), got {pfa!r}")
        object.__setattr__(self, "false_alarm_probability", float(pfa))
        for name in ("local_maxima", "wrap_doppler"):
            value = getattr(self, name)
            if not isinstance(value, (bool, np.bool_)):
                raise ConfigError(f"CfarConfig.{name} must be True or False, got {value!r}")
            object.__setattr__(self, name, bool(value))

    @property
    def window_half_widths(self) -> tuple[int, int]:
        """Half-widths (range, doppler) of the full window, guard plus training [cells]."""
        return (
            self.guard_cells[0] + self.training_cells[0],
            self.guard_cells[1] + self.training_cells[1],
        )


@dataclass(frozen=True, eq=False)
class Detections:
    """Cells declared targets by a CFAR detector, sorted by decreasing power.

    All fields have the same length ``k`` (``len(detections)``); the arrays are stored
    read-only. In the paper's terms each detection is a cell (m_k, n_k), one "synthetic
    target" that may hold several scatterers (Eq. 15).

    Raises
    ------
    DataFormatError
        If a field is not 1-D or the fields differ in length.
    """

    range_bins: NDArray[np.int64]
    """(k,) range bin of each detection (axis 0 of the power map)."""
    doppler_bins: NDArray[np.int64]
    """(k,) unshifted Doppler bin 0 .. n_doppler - 1 of each detection (axis 1 of the power map);
    see :func:`radar_odom.dsp.range_doppler.signed_doppler_bins` for the signed bin."""
    power: NDArray[np.float64]
    """(k,) power of the detected cell, in the units of the power map."""
    noise_power: NDArray[np.float64]
    """(k,) mean power of the cell's training cells, the local noise estimate, in the units of
    the power map."""
    snr_db: NDArray[np.float64]
    """(k,) ``10 log10(power / noise_power)`` [dB]: signal plus noise over noise; +inf when the
    training cells are all zero."""

    def __post_init__(self) -> None:
        dtypes = {
            "range_bins": np.int64,
            "doppler_bins": np.int64,
            "power": np.float64,
            "noise_power": np.float64,
            "snr_db": np.float64,
        }
        n = None
        for name, dtype in dtypes.items():
            arr = np.array(getattr(self, name), dtype=dtype)
            if arr.ndim != 1:
                raise DataFormatError(f"Detections.{name} must have shape (k,), got {arr.shape}")
            if n is None:
                n = arr.shape[0]
            elif arr.shape[0] != n:
                raise DataFormatError(
                    f"Detections.{name} must have the length {n} of range_bins, got {arr.shape[0]}"
                )
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def subset(self, mask: ArrayLike) -> "Detections":
        """The detections selected by a boolean mask or index array, in the same order.

        Parameters
        ----------
        mask : (k,) bool array, int index array or slice
            Which detections to keep (an index array may also reorder them).

        Returns
        -------
        Detections
            A new object; ``self`` is not changed.
        """
        return Detections(
            range_bins=self.range_bins[mask],
            doppler_bins=self.doppler_bins[mask],
            power=self.power[mask],
            noise_power=self.noise_power[mask],
            snr_db=self.snr_db[mask],
        )

    def __len__(self) -> int:
        return int(self.range_bins.shape[0])


def cfar_threshold_factor(
    n_training: int | ArrayLike,
    false_alarm_probability: float,
    n_integrated: int = 1,
) -> float | NDArray[np.float64]:
    """Cell-averaging CFAR threshold factor for a given number of training cells.

    Parameters
    ----------
    n_training : int or (...) array of int
        Number N of training cells averaged into the noise estimate, at least 1.
    false_alarm_probability : float
        Requested false-alarm probability, in (0, 1).
    n_integrated : int
        Number K of independent complex channels whose ``|.|^2`` were summed into each cell
        (1 for a single channel).

    Returns
    -------
    float or (...) float64 array
        Factor alpha such that ``power > alpha * mean(training)`` has probability
        ``false_alarm_probability`` for a noise-only cell; same shape as ``n_training``
        (a Python float for a scalar).

    Raises
    ------
    ConfigError
        If ``false_alarm_probability`` is not in (0, 1), ``n_integrated`` is not a positive
        integer, or ``n_training`` holds non-integers or values below 1.

    Notes
    -----
    Under noise alone each cell is Gamma(K, sigma^2) distributed (exponential for K = 1).
    With X the cell under test and S the sum of N independent training cells,
    ``X / (X + S) ~ Beta(K, N K)``, and ``X > alpha S / N`` is ``X / (X + S) > alpha / (N + alpha)``.
    So ``alpha / (N + alpha) = b`` where ``b = I^{-1}(K, N K; 1 - pfa)`` is the inverse regularised
    incomplete beta function, that is ``alpha = N b / (1 - b)``. ``b`` is computed with
    :func:`scipy.special.betainccinv` (the inverse of the complement, at ``pfa``) and ``1 - b``,
    by symmetry, as ``I^{-1}(N K, K; pfa)``, so that alpha keeps its accuracy for very small
    ``pfa`` and few training cells (b close to 1). For K = 1 this is the classic
    ``alpha = N (pfa^(-1/N) - 1)`` [1]_. As N grows alpha tends to the known-noise threshold
    over the mean cell power, the upper ``pfa`` quantile of Gamma(K, 1) divided by K
    (``-ln pfa`` for K = 1).

    References
    ----------
    .. [1] M. A. Richards, "Fundamentals of Radar Signal Processing", 2nd ed., McGraw-Hill,
       2014, section 7.4.
    """
    pfa = false_alarm_probability
    if not _is_probability(pfa):
        raise ConfigError(f"false_alarm_probability must be in (0, 1), got {pfa!r}")
    if not _is_int(n_integrated) or n_integrated < 1:
        raise ConfigError(f"n_integrated must be a positive integer, got {n_integrated!r}")
    n = np.asarray(n_training)
    if n.dtype.kind not in "iu" or n.size == 0 or np.any(n < 1):
        raise ConfigError(f"n_training must be positive integers, got {n_training!r}")
    k = float(n_integrated)
    n_float = n.astype(np.float64)
    # b and 1 - b each from its own inverse, so that neither loses digits when the other is near 1
    b = special.betainccinv(k, n_float * k, float(pfa))
    one_minus_b = special.betaincinv(n_float * k, k, float(pfa))
    alpha = n_float * b / one_minus_b
    if alpha.ndim == 0:
        return float(alpha)
    return alpha


def _as_power_map(power_map: ArrayLike) -> NDArray[np.float64]:
    data = np.asarray(power_map)
    if data.ndim != 2:
        raise DataFormatError(f"power_map must have shape (n_range, n_doppler), got shape {data.shape}")
    if data.shape[0] < 1 or data.shape[1] < 1:
        raise DataFormatError(
            f"power_map must have at least one range and one Doppler bin, got shape {data.shape}"
        )
    if data.dtype.kind not in "biuf":
        raise DataFormatError(f"power_map must be real, non-negative power (|Z|^2), got dtype {data.dtype}")
    data = data.astype(np.float64, copy=False)
    if not np.all(np.isfinite(data)):
        raise DataFormatError(
            f"power_map must be finite, got {int(np.count_nonzero(~np.isfinite(data)))} NaN or infinite cells"
        )
    if np.any(data < 0):
        raise DataFormatError(
            f"power_map must be non-negative, got {int(np.count_nonzero(data < 0))} negative cells "
            f"(minimum {data.min():.4g})"
        )
    return data


def _check_config(config: CfarConfig | None) -> CfarConfig:
    if config is None:
        return CfarConfig()
    if not isinstance(config, CfarConfig):
        raise ConfigError(f"config must be a CfarConfig or None, got {type(config).__name__}")
    return config


def _modes(config: CfarConfig) -> tuple[str, str]:
    return "constant", ("wrap" if config.wrap_doppler else "constant")


def _box_sum(data: NDArray[np.float64], half: tuple[int, int], modes: tuple[str, str]) -> NDArray[np.float64]:
    """Sum over the (2 h_r + 1) x (2 h_d + 1) box centred on every cell, outside cells zero or wrapped."""
    out = data
    for axis, (h, mode) in enumerate(zip(half, modes)):
        if h > 0:
            out = ndimage.correlate1d(out, np.ones(2 * h + 1), axis=axis, mode=mode, cval=0.0)
    return out


@functools.lru_cache(maxsize=32)
def _training_counts(shape: tuple[int, int], config: CfarConfig) -> NDArray[np.int64]:
    """Training cells of every cell of a map of this shape (read-only, cached)."""
    modes = _modes(config)
    ones = np.ones(shape)
    counts = np.rint(
        _box_sum(ones, config.window_half_widths, modes) - _box_sum(ones, config.guard_cells, modes)
    ).astype(np.int64)
    counts.setflags(write=False)
    return counts


@functools.lru_cache(maxsize=32)
def _threshold_map(shape: tuple[int, int], config: CfarConfig, n_integrated: int) -> NDArray[np.float64]:
    """Threshold factor alpha(N) of every cell (inf where N = 0), read-only, cached."""
    counts = _training_counts(shape, config)
    distinct, inverse = np.unique(counts, return_inverse=True)
    usable = distinct > 0
    factors = np.full(distinct.shape, np.inf)
    if np.any(usable):
        factors[usable] = cfar_threshold_factor(distinct[usable], config.false_alarm_probability, n_integrated)
    alpha = factors[inverse.reshape(shape)]
    alpha.setflags(write=False)
    return alpha


def training_statistics(
    power_map: ArrayLike,
    config: CfarConfig | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Noise estimate and number of training cells of every cell of a power map.

    Parameters
    ----------
    power_map : (n_range, n_doppler) real array
        Non-negative cell powers, range bins along axis 0, unshifted Doppler bins along axis 1.
    config : CfarConfig, optional
        Window settings (default :class:`CfarConfig()`); ``false_alarm_probability`` and
        ``local_maxima`` are not used here.

    Returns
    -------
    noise_power : (n_range, n_doppler) float64 array
        Mean power of each cell's training cells; NaN where a cell has no training cell.
    n_training : (n_range, n_doppler) int64 array
        Number of training cells of each cell: the full ring
        ``(2 (g_r + t_r) + 1)(2 (g_d + t_d) + 1) - (2 g_r + 1)(2 g_d + 1)`` away from the
        range edges (and from the Doppler edges without ``wrap_doppler``), fewer near them.

    Raises
    ------
    DataFormatError
        If the map is not 2-D, finite and non-negative.
    ConfigError
        If ``wrap_doppler`` is set and the Doppler window is longer than the Doppler axis
        (a cell would be its own training cell).

    Notes
    -----
    The sums are box sums along each axis (range zero-padded, Doppler wrapped or zero-padded),
    the outer box minus the guard box; the counts are the same box sums of a map of ones.
    """
    data = _as_power_map(power_map)
    config = _check_config(config)
    n_doppler = data.shape[1]
    outer = config.window_half_widths
    if config.wrap_doppler and 2 * outer[1] + 1 > n_doppler:
        raise ConfigError(
            f"CfarConfig.guard_cells[1] + training_cells[1] = {outer[1]}: the Doppler window of "
            f"{2 * outer[1] + 1} cells does not fit in the {n_doppler} Doppler bins of power_map "
            "with wrap_doppler=True"
        )
    modes = _modes(config)
    guard = config.guard_cells
    sums = _box_sum(data, outer, modes) - _box_sum(data, guard, modes)
    np.maximum(sums, 0.0, out=sums)  # rounding of outer minus guard must not go below zero
    counts = _training_counts(data.shape, config)
    with np.errstate(invalid="ignore", divide="ignore"):
        noise = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return noise, counts


def ca_cfar_2d(
    power_map: ArrayLike,
    config: CfarConfig | None = None,
    n_integrated: int = 1,
) -> Detections:
    """Detect targets on a range-Doppler power map with two-dimensional cell-averaging CFAR.

    Parameters
    ----------
    power_map : (n_range, n_doppler) real array
        Non-negative cell powers ``|Z|^2`` (or their sum over ``n_integrated`` channels), range
        bins along axis 0, unshifted Doppler bins along axis 1.
    config : CfarConfig, optional
        Guard and training windows, false-alarm probability, local-maximum filter and Doppler
        wrapping (default :class:`CfarConfig()`).
    n_integrated : int
        Number K of independent complex channels whose ``|.|^2`` were summed non-coherently into
        each cell (1 for a single channel, as the paper's reference element). It sets the
        noise-only distribution of a cell, Gamma(K), and so the threshold factor.

    Returns
    -------
    Detections
        The detected cells, sorted by decreasing power (ties by range bin, then Doppler bin).

    Raises
    ------
    DataFormatError
        If the map is not 2-D, finite and non-negative.
    ConfigError
        If ``config`` or ``n_integrated`` is invalid, or the wrapped Doppler window is longer
        than the Doppler axis.

    Notes
    -----
    A cell with N training cells of mean power ``P_n`` is detected when
    ``power > alpha(N) P_n``, with ``alpha(N) = N b / (1 - b)`` and ``b`` solving
    ``P(Beta(K, N K) > b) = pfa`` (see :func:`cfar_threshold_factor`; for K = 1,
    ``alpha = N (pfa^(-1/N) - 1)``). For independent noise-only cells this gives the requested
    false-alarm probability exactly, also near the range edges where N is smaller. Windowing
    the spectra correlates neighbouring cells; the guard cells keep them out of the estimate.
    With ``local_maxima`` a detection must also equal the maximum of its 3 x 3 neighbourhood,
    so cells of a plateau of equal power are all kept. Cells without training cells are never
    detected.

    References
    ----------
    .. [1] M. A. Richards, "Fundamentals of Radar Signal Processing", 2nd ed., McGraw-Hill,
       2014, section 7.4 (cell-averaging CFAR).
    """
    data = _as_power_map(power_map)
    config = _check_config(config)
    if not _is_int(n_integrated) or n_integrated < 1:
        raise ConfigError(f"n_integrated must be a positive integer, got {n_integrated!r}")
    noise, counts = training_statistics(data, config)

    alpha = _threshold_map(data.shape, config, int(n_integrated))
    with np.errstate(invalid="ignore"):
        detected = (counts > 0) & (data > alpha * noise)
    if config.local_maxima:
        # 'nearest' repeats an edge cell, which never changes a 3 x 3 maximum: no wrap in range.
        doppler_mode = "wrap" if config.wrap_doppler else "nearest"
        local_max = ndimage.maximum_filter(data, size=3, mode=("nearest", doppler_mode))
        detected &= data == local_max

    r, d = np.nonzero(detected)
    power = data[r, d]
    order = np.argsort(-power, kind="stable")
    r, d, power = r[order], d[order], power[order]
    noise_power = noise[r, d]
    with np.errstate(divide="ignore"):
        snr_db = 10.0 * np.log10(power / noise_power)
    return Detections(
        range_bins=r.astype(np.int64),
        doppler_bins=d.astype(np.int64),
        power=power,
        noise_power=noise_power,
        snr_db=snr_db,
    )


@functools.lru_cache(maxsize=64)
def os_threshold_factor(n_training: int, rank: int, false_alarm_probability: float, n_integrated: int = 1) -> float:
    """Threshold factor alpha of an ordered-statistic CFAR on Gamma(K) noise cells.

    Parameters
    ----------
    n_training : int
        Training cells N around the cell under test.
    rank : int
        The k-th smallest training cell (1 <= k <= N) is the noise estimate.
    false_alarm_probability : float
        Requested probability that a noise-only cell exceeds ``alpha * X_(k)``, in (0, 1).
    n_integrated : int
        K complex channels summed non-coherently into each cell (noise-only cell ~ Gamma(K)).

    Returns
    -------
    float
        alpha with ``E_t[ P(Gamma(K) > alpha F^-1(t)) ] = pfa``, t ~ Beta(k, N - k + 1) the
        probability-integral transform of the k-th order statistic (F the Gamma(K) cdf),
        evaluated by Gauss-Legendre quadrature over t.

    Raises
    ------
    ConfigError
        If a count is out of range or the probability is not in (0, 1).
    """
    from scipy import optimize, stats

    if not (_is_int(n_training) and _is_int(rank) and _is_int(n_integrated)) or not 1 <= rank <= n_training or n_integrated < 1:
        raise ConfigError(
            f"os_threshold_factor: need 1 <= rank <= n_training and n_integrated >= 1, got {rank}, {n_training}, {n_integrated}"
        )
    if not _is_probability(false_alarm_probability):
        raise ConfigError(f"os_threshold_factor: false_alarm_probability must be in (0, 1), got {false_alarm_probability!r}")
    nodes, w = np.polynomial.legendre.leggauss(200)
    t = (nodes + 1) / 2
    # density of the order statistic's t, on the quadrature nodes (weights sum to 1)
    dens = stats.beta.pdf(t, rank, n_training - rank + 1) * w / 2
    dens /= dens.sum()
    y = stats.gamma.ppf(t, n_integrated)
    log_pfa = np.log(false_alarm_probability)

    def excess(log_alpha: float) -> float:
        tail = stats.gamma.sf(np.exp(log_alpha) * y, n_integrated)
        return float(np.log(np.sum(dens * tail) + 1e-300) - log_pfa)

    return float(np.exp(optimize.brentq(excess, -5.0, 12.0, xtol=1e-10)))


def os_cfar_2d(
    power_map: ArrayLike,
    config: CfarConfig | None = None,
    n_integrated: int = 1,
    rank_fraction: float = 0.75,
) -> Detections:
    """Detect targets with a two-dimensional ordered-statistic CFAR (OS-CFAR).

    The noise estimate of a cell is the k-th smallest of its training cells (k = rank_fraction
    N), not their mean: along a dense ridge of scatterers (a wall, a row of parked cars) the
    strong training cells raise a cell-averaging threshold and mask their neighbours, while
    an order statistic ignores up to N - k of them.

    Parameters
    ----------
    power_map : (n_range, n_doppler) real array
        Non-negative cell powers (or their sum over ``n_integrated`` channels), range bins
        along axis 0, unshifted Doppler bins along axis 1.
    config : CfarConfig, optional
        Guard and training windows, false-alarm probability, local-maximum filter and
        Doppler wrapping, as for :func:`ca_cfar_2d`.
    n_integrated : int
        Channels K summed non-coherently into each cell (noise-only cell ~ Gamma(K)).
    rank_fraction : float
        k / N, in (0, 1].

    Returns
    -------
    Detections
        Sorted by decreasing power; ``noise_power`` is the order statistic scaled to the
        mean of a noise-only cell (so ``snr_db`` is comparable to the CA-CFAR's).

    Raises
    ------
    DataFormatError
        If the map is not 2-D, finite and non-negative.
    ConfigError
        If ``config``, ``n_integrated`` or ``rank_fraction`` is invalid.

    Notes
    -----
    The range axis is reflected at its ends (every cell has the full N training cells); the
    Doppler axis wraps with ``wrap_doppler``. Threshold: ``power > alpha X_(k)`` with alpha
    from :func:`os_threshold_factor`.

    References
    ----------
    .. [1] H. Rohling, "Radar CFAR thresholding in clutter and multiple target situations",
       IEEE Trans. Aerospace and Electronic Systems, AES-19(4), pp. 608-621, 1983.
    """
    from scipy import stats

    data = _as_power_map(power_map)
    config = _check_config(config)
    if not _is_int(n_integrated) or n_integrated < 1:
        raise ConfigError(f"n_integrated must be a positive integer, got {n_integrated!r}")
    if not (isinstance(rank_fraction, (int, float)) and 0 < rank_fraction <= 1):
        raise ConfigError(f"rank_fraction must be in (0, 1], got {rank_fraction!r}")
    (hr, hd), (gr, gd) = config.window_half_widths, config.guard_cells
    footprint = np.ones((2 * hr + 1, 2 * hd + 1), dtype=bool)
    footprint[hr - gr : hr + gr + 1, hd - gd : hd + gd + 1] = False
    n_train = int(np.count_nonzero(footprint))
    rank = max(1, min(n_train, int(round(rank_fraction * n_train))))
    # Pad (range reflected, Doppler wrapped or reflected), filter, crop: rank_filter takes one mode.
    padded = np.pad(data, ((hr, hr), (0, 0)), mode="reflect")
    padded = np.pad(padded, ((0, 0), (hd, hd)), mode="wrap" if config.wrap_doppler else "reflect")
    order_stat = ndimage.rank_filter(padded, rank - 1, footprint=footprint)[hr : hr + data.shape[0], hd : hd + data.shape[1]]
    alpha = os_threshold_factor(n_train, rank, config.false_alarm_probability, int(n_integrated))
    with np.errstate(invalid="ignore"):
        detected = (order_stat > 0) & (data > alpha * order_stat)
    if config.local_maxima:
        local_max = ndimage.maximum_filter(data, size=3, mode=("nearest", "wrap" if config.wrap_doppler else "nearest"))
        detected &= data == local_max
    r, d = np.nonzero(detected)
    power = data[r, d]
    order = np.argsort(-power, kind="stable")
    r, d, power = r[order], d[order], power[order]
    # the median-ish order statistic of Gamma(K) noise, scaled to the noise mean K
    scale = n_integrated / stats.gamma.ppf(rank / (n_train + 1), n_integrated)
    noise_power = order_stat[r, d] * scale
    with np.errstate(divide="ignore"):
        snr_db = 10.0 * np.log10(power / noise_power)
    return Detections(
        range_bins=r.astype(np.int64),
        doppler_bins=d.astype(np.int64),
        power=power,
        noise_power=noise_power,
        snr_db=snr_db,
    )


_MAX_SCALLOPING_POWER_LOSS = 0.405
"""Power of a rectangular-window DFT peak half a bin off (-3.92 dB)."""


def suppress_sidelobes(
    detections: Detections, n_doppler: int, margin_db: float = 3.0, n_range: int | None = None
) -> Detections:
    """Drop detections that can be sidelobes of stronger ones (rectangular window).

    Without a window, a strong scatterer's range and Doppler sidelobes (-13.3 dB, then
    falling as 1 / (pi k)^2 in power) are local maxima above the noise, so CFAR reports them
    as detections that copy the scatterer. A detection is dropped when a stronger one lies in
    the same range row (+-1 bin) or Doppler column (+-1 bin), ``k`` bins away along the other
    axis, and its power is below that one's sidelobe envelope
    ``margin / (pi^2 (k - 1/2)^2) / 0.405`` (the envelope at the nearest possible distance,
    relative to a peak that may have lost its 3.9 dB scalloping).

    Parameters
    ----------
    detections : Detections
        Sorted by decreasing power, as :func:`ca_cfar_2d` returns them.
    n_doppler : int
        Doppler bins (the axis is circular).
    margin_db : float
        How far above the envelope a detection still counts as a possible sidelobe [dB].
    n_range : int, optional
        Range bins of the map: the fast-time DFT is circular too, so a strong near scatterer's
        sidelobes reappear at the far end of the range axis (complex samples); None measures
        range distances without wrapping.

    Returns
    -------
    Detections
        The kept detections, in the same order.
    """
    k = len(detections)
    if k < 2:
        return detections
    m = detections.range_bins
    n = detections.doppler_bins
    dm = np.abs(m[:, None] - m[None, :])
    if n_range is not None:
        dm = np.minimum(dm, n_range - dm)
    dn = np.abs(n[:, None] - n[None, :])
    dn = np.minimum(dn, n_doppler - dn)
    along = np.where(dm <= 1, dn, np.where(dn <= 1, dm, 0)).astype(np.float64)  # distance along the sidelobe axis
    with np.errstate(divide="ignore"):
        envelope = 10 ** (margin_db / 10) / (np.pi**2 * (along - 0.5) ** 2) / _MAX_SCALLOPING_POWER_LOSS
    envelope[along < 2] = 0.0  # neighbours are handled by the local-maximum filter
    stronger = np.tril(np.ones((k, k), dtype=bool), -1)  # row j, column i < j: i is stronger
    dominated = np.any(stronger & (detections.power[:, None] < envelope * detections.power[None, :]), axis=1)
    return detections.subset(~dominated)
