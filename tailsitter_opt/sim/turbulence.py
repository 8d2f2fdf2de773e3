"""Seeded Dryden turbulence (MIL-F-8785C, low altitude), as a wind disturbance time series.

Model (MIL-F-8785C, sec. 3.7.2.3 and Table / Fig. "low-altitude turbulence"; the same forms as
MIL-HDBK-1797), with ``h`` the altitude above ground [ft] (10 ft <= h <= 1000 ft) and ``W20`` the
wind speed at 20 ft [ft/s]:

* scale lengths ``L_w = h``, ``L_u = L_v = h / (0.177 + 0.000823 h)^1.2``  [ft]
* intensities ``sigma_w = 0.1 W20``, ``sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4``
* shaping filters driven by unit-intensity white noise (``E[n(t) n(t+tau)] = delta(tau)``;
  normalised here so that the output variance is exactly ``sigma^2``), ``T = L / V``::

      H_u(s) = sigma_u sqrt(2 T_u) / (1 + T_u s)
      H_v(s) = sigma_v sqrt(T_v) (1 + sqrt(3) T_v s) / (1 + T_v s)^2     (and w with L_w, sigma_w)

Intensity levels of the specification: ``W20`` = 15 kt (light), 30 kt (moderate), 45 kt (severe).

The filters are discretised exactly (zero-order hold of the noise, which is piecewise constant
with variance ``1/dt`` per sample) at the physics step.  Taylor's frozen-turbulence hypothesis
needs a speed ``V`` through the gust field; a tail-sitter hovers, so ``V`` here is a fixed
reference speed (``airspeed`` argument, default 10 m/s, the transition's order of speed), not
the instantaneous airspeed.  Axes: ``u`` along the mean wind direction (north if there is no
mean wind), ``v`` horizontal and perpendicular to it, ``w`` vertical (NED down).  The sequence is
reproducible from ``seed`` (one ``numpy`` SeedSequence child per component, so a
shorter series is a prefix of a longer one).

Speed: the filter coefficients are kept in the disk cache (keyed by the filter parameters and
the step; their last bits come from LAPACK, so every process on a machine then shares them); the
filters run through ``scipy.signal.lfilter``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tailsitter_opt._backend import BoundedCache
from tailsitter_opt._cache import cached_data, function_key

__all__ = ["Dryden", "INTENSITY_KT"]

FT = 0.3048           # [m]
KT = 0.514444         # [m/s]
INTENSITY_KT = {"light": 15.0, "moderate": 30.0, "severe": 45.0}


@dataclass(frozen=True)
class Dryden:
    """Dryden low-altitude turbulence (MIL-F-8785C).

    Parameters
    ----------
    intensity : {"light", "moderate", "severe"} or float
        Level, or the wind speed at 20 ft ``W20`` [m/s].
    altitude : float  [m]
        Height above ground (clamped to the specification's 10..1000 ft).
    airspeed : float  [m/s]
        Reference speed through the frozen gust field (Taylor's hypothesis).
    """
    intensity: object = "light"
    altitude: float = 10.0
    airspeed: float = 10.0

    def __post_init__(self):
        if isinstance(self.intensity, str) and self.intensity not in INTENSITY_KT:
            raise ValueError(f"turbulence intensity must be one of {sorted(INTENSITY_KT)} or W20 in m/s, "
                             f"got {self.intensity!r}")
        if not isinstance(self.intensity, str) and not float(self.intensity) >= 0:
            raise ValueError(f"turbulence W20 must be >= 0 m/s, got {self.intensity}")
        if not self.airspeed > 0:
            raise ValueError(f"turbulence reference airspeed must be positive, got {self.airspeed} m/s")
        if not self.altitude > 0:
            raise ValueError(f"turbulence altitude must be positive, got {self.altitude} m")

    @property
    def w20(self) -> float:
        """Wind speed at 20 ft [m/s]."""
        if isinstance(self.intensity, str):
            return INTENSITY_KT[self.intensity] * KT
        return float(self.intensity)

    def parameters(self) -> dict:
        """Scale lengths [m] and intensities [m/s] of the u, v, w components."""
        h = float(np.clip(self.altitude / FT, 10.0, 1000.0))
        Lw = h
        Lu = h / (0.177 + 0.000823 * h) ** 1.2
        sw = 0.1 * self.w20
        su = sw / (0.177 + 0.000823 * h) ** 0.4
        return {"L_u": Lu * FT, "L_v": Lu * FT, "L_w": Lw * FT, "sigma_u": su, "sigma_v": su, "sigma_w": sw,
                "airspeed": self.airspeed, "altitude_ft": h, "W20": self.w20}

    def _filters(self, dt):
        from scipy.linalg import expm  # on use: keeps `import tailsitter_opt.sim` light
        P = self.parameters()
        V = self.airspeed
        out = []
        # u: first order
        T = P["L_u"] / V
        out.append((np.array([[-1 / T]]), np.array([[1 / T]]), np.array([[P["sigma_u"] * np.sqrt(2 * T)]]),
                    np.zeros((1, 1))))
        for key in ("v", "w"):
            T = P[f"L_{key}"] / V
            k = P[f"sigma_{key}"] * np.sqrt(T)
            # (1 + sqrt3 T s)/(1 + T s)^2 = (sqrt3/T s + 1/T^2)/(s^2 + 2/T s + 1/T^2), controllable form
            A = np.array([[0.0, 1.0], [-1 / T ** 2, -2 / T]])
            B = np.array([[0.0], [1.0]])
            C = k * np.array([[1 / T ** 2, np.sqrt(3) / T]])
            out.append((A, B, C, np.zeros((1, 1))))
        disc = []
        for A, B, C, _D in out:
            n = A.shape[0]
            M = np.zeros((n + 1, n + 1))
            M[:n, :n], M[:n, n:] = A * dt, B * dt
            E = expm(M)
            disc.append((E[:n, :n], E[:n, n:], C))
        return disc

    def filter_coefficients(self, dt: float) -> tuple:
        """Per component u, v, w: ``(num, den, burn)`` of the discrete shaping filter at step ``dt``
        [s] (``burn``: samples run in before the first one).  :meth:`sample` accepts them back, so
        that many series share coefficients computed once (their last bits come from LAPACK and may
        differ between processes with different BLAS threading); kept in the disk cache."""
        key = function_key("dryden", self.parameters(), float(dt), _FILTER_VERSION)
        return _COEFFS.get_or_build(key, lambda: cached_data("dryden_filters", key,
                                                               lambda: self._coefficients(dt))[0])

    def _coefficients(self, dt: float) -> tuple:
        from scipy import signal  # on use: scipy.signal costs ~0.7 s to import
        out = []
        for Ad, Bd, C in self._filters(dt):
            # discrete transfer function of x+ = Ad x + Bd n, y = C x (one step of delay)
            num, den = signal.ss2tf(Ad, Bd, C, np.zeros((1, 1)))
            T = -1.0 / np.max(np.real(np.linalg.eigvals(Ad) - 1.0)) * dt  # slowest time constant [s]
            burn = int(min(12 * T / dt, 2_000_000)) + 1   # start stationary: e^-12 of the initial state left
            out.append((tuple(float(v) for v in num[0]), tuple(float(v) for v in den), burn))
        return tuple(out)

    def sample(self, n: int, dt: float, seed=None, mean_wind=(0.0, 0.0, 0.0), coefficients=None) -> np.ndarray:
        """``n`` gust samples at step ``dt`` [s], NED [m/s], shape ``(n, 3)`` (mean wind excluded).

        The filters run in from rest over 12 of their slowest time constants before the first
        sample, so the series is statistically stationary from its start.  ``coefficients``:
        those of :meth:`filter_coefficients` at this ``dt`` (computed here if omitted)."""
        if n < 1 or not dt > 0:
            raise ValueError(f"need n >= 1 and dt > 0, got n={n}, dt={dt}")
        from scipy import signal
        rngs = [np.random.default_rng(ss) for ss in np.random.SeedSequence(seed).spawn(3)]
        coefficients = self.filter_coefficients(dt) if coefficients is None else coefficients
        comps = []
        for (num, den, burn), rng in zip(coefficients, rngs):
            noise = rng.standard_normal(n + burn) / np.sqrt(dt)
            comps.append(signal.lfilter(np.asarray(num, float), np.asarray(den, float), noise)[burn:])
        u, v, w = comps
        mw = np.asarray(mean_wind, float)
        hdg = np.arctan2(mw[1], mw[0]) if np.hypot(mw[0], mw[1]) > 1e-9 else 0.0
        ch, sh = np.cos(hdg), np.sin(hdg)
        return np.column_stack([ch * u - sh * v, sh * u + ch * v, w])


#: version of the coefficient computation (part of their disk-cache key: change it with the code)
_FILTER_VERSION = 1


_COEFFS = BoundedCache(16)
