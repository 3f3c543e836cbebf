"""Identify a boat's surge response to its speed command from a run: the time constant
T_u, the gain K and the cap of  d u/dt = (sat(K u_d) - u) / T_u  (the model the
observer predicts the surge with when no sensor measures it: autopilot/core/surge_model.py,
docs/observers.md "Without a water-speed sensor").

    python tools/identify_surge.py RUN_DIR_OR_TLOG... [--vehicle N]
                                   [--response heading|groundspeed|airspeed]
                                   [--cap M/S] [--fit-current] [--dt S] [--json FILE]
    python tools/identify_surge.py --plant SCENARIO [--vehicle N] [--json FILE]

From a tlog (a companion's, as ``cpf`` writes them in ``RUN_DIR/mavlink/``, or MAVProxy's
of a real boat): the command is the companion's SET_POSITION_TARGET_LOCAL_NED vx (body
frames; in a local frame, the speed of (vx, vy)); the response ("heading", the default)
the heading projection of LOCAL_POSITION_NED's (vx, vy) on ATTITUDE's yaw, which is
the speed ArduPilot Rover's speed loop holds, or VFR_HUD's groundspeed or airspeed (a
boat with a water-speed sensor). Both are sampled on a grid of ``--dt`` (the command
held, the response interpolated), cut into segments where either stream stops for more
than a second (the boat not commanded). ``--plant SCENARIO``: our own plant (the
scenario's vehicle model, inner loop and sensor noise), in process, driven through a
staircase of commands on a straight line; the response is its measured surge.

The fit is output error: the model, run from each segment's first response sample on
its commands, against the response, least squares over (T_u, K) (scipy), with the cap
too when the model without one predicts speeds the boat never held (at most the logged
WP_SPEED or ``--cap``, else the cap is that). Where commands were held long enough for
the response to settle (5 T_u; a staircase), K is their steady ratio and the fit is
over T_u alone: the gain is what the current estimate carries on a straight leg, and a
first-order fit of a response that is not quite first order trades some of it for the
transients. A staircase of held commands is the run to identify from; a mission's
commands are noisy and, over ground, the current is in the response: with the ground
velocity as the response a current adds h'v_c to it, and ``--fit-current`` fits a
constant current (N, E) alongside (it needs headings that differ: reciprocal legs). Prints the parameters with 1-sigma errors, the residual and
the table to put in the scenario: ``[[vehicles]] surge_response = {...}``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from runtime.errors import ConfigError  # noqa: E402
from tools.surge_tlog import (MIN_SEGMENT_S, RESPONSES, read_tlog,  # noqa: E402,F401
                              segments, tlogs_of)

@dataclass
class Fit:
    time_constant_s: float
    gain: float
    cap_mps: float | None
    cap_fitted: bool
    time_constant_sigma_s: float
    gain_sigma: float
    gain_from: str                 # "steady": held commands' settled ratio; "fit"
    current_mps: tuple | None
    rms_residual_mps: float
    r_squared: float
    samples: int
    segments: int
    response: str

    def toml(self) -> str:
        cap = "" if self.cap_mps is None else f", cap_mps = {self.cap_mps:.3g}"
        return (f"surge_response = {{ time_constant_s = {self.time_constant_s:.3g}, "
                f"gain = {self.gain:.4g}{cap} }}")




# ---- the fit ------------------------------------------------------------------------------

def simulate(u: np.ndarray, y0: float, T: float, K: float, cap: float, dt: float) -> np.ndarray:
    """The model's response to commands u (held over dt each) from y0: y_hat[k] at the
    start of period k (exact for a held input)."""
    from scipy.signal import lfilter
    a = math.exp(-dt / T)
    w = np.clip(K * u, -cap, cap)
    # y[k+1] = a y[k] + (1 - a) w[k], y[0] = y0
    y, _ = lfilter([0.0, 1.0 - a], [1.0, -a], w, zi=[y0])
    return y


def held_samples(u: np.ndarray, dt: float, settle_s: float) -> np.ndarray:
    """True where the command has been held (within 1 mm/s) for at least ``settle_s``:
    the response has settled there, so it measures the steady-state gain alone."""
    out = np.zeros(len(u), dtype=bool)
    n = max(1, round(settle_s / dt))
    start = 0
    for k in range(1, len(u) + 1):
        if k == len(u) or abs(u[k] - u[k - 1]) > 1e-3:
            if k - start > n:
                out[start + n:k] = True
            start = k
    return out


def steady_gain(segs, dt: float, settle_s: float, cap: float, fit_current: bool):
    """(K, its 1-sigma) from the settled samples by linear least squares (y = K u [+ the
    current's projection]), or None if fewer than 10 s of them below the cap."""
    rows, ys = [], []
    for u, y, psi in segs:
        keep = held_samples(u, dt, settle_s) & (np.abs(u) < 0.98 * cap)
        cols = [u[keep]] + ([np.cos(psi[keep]), np.sin(psi[keep])] if fit_current else [])
        rows.append(np.column_stack(cols))
        ys.append(y[keep])
    A, b = np.vstack(rows), np.concatenate(ys)
    if len(b) * dt < 10.0 or not np.any(A[:, 0]):
        return None
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    r = b - A @ x
    s2 = float(r @ r) / max(1, len(b) - A.shape[1])
    cov = np.linalg.pinv(A.T @ A) * s2
    return float(x[0]), float(math.sqrt(max(0.0, cov[0, 0])))


def identify(segs, dt: float, cap: float | None = None, fit_current: bool = False,
             response: str = "heading") -> Fit:
    """Least-squares output-error fit of (T_u, K[, cap][, current]) to ``segs``. Where
    the commands were held long enough for the response to settle (a staircase), K is
    their steady-state ratio and the fit is over T_u (and the cap, the current) alone: a
    first-order fit of a response that is not quite first order (an overshoot, a thrust-
    limited acceleration) would otherwise trade some of the gain for the transients, and
    the gain is what the current estimate carries on a straight leg."""
    if not segs:
        raise ValueError(f"no stretch of at least {MIN_SEGMENT_S:g} s with commands and responses")
    first = _fit(segs, dt, cap, fit_current, None, response)
    held_cap = first.cap_mps if first.cap_mps is not None else math.inf
    steady = steady_gain(segs, dt, max(3.0, 5.0 * first.time_constant_s), held_cap, fit_current)
    if steady is None:
        return first
    return _fit(segs, dt, cap, fit_current, steady, response)


def _fit(segs, dt, cap, fit_current, gain, response) -> Fit:
    """One output-error fit; ``gain`` (K, sigma) fixes K, else it is fitted. The cap is
    ``cap`` (WP_SPEED, --cap; None: none) unless the model without it predicts speeds the
    boat never held: then it is fitted too, at most ``cap``."""
    y_all = np.concatenate([s[1] for s in segs])
    smooth = np.convolve(y_all, np.ones(10) / 10, mode="valid") if len(y_all) >= 10 else y_all
    held = float(np.max(np.abs(smooth)))
    limit = math.inf if cap is None else cap
    best, unpack = _solve(segs, dt, gain, None, limit, fit_current)
    T, K, c, cur = unpack(best.x)
    predicted = max(float(np.max(np.abs(simulate(u, y[0], T, K, c, dt)))) for u, y, _ in segs)
    fit_cap = predicted > 1.05 * held and held < limit
    if fit_cap:
        best, unpack = _solve(segs, dt, gain, min(held, limit), limit, fit_current)
    T, K, c, cur = unpack(best.x)
    res = best.fun
    n, m = len(res), len(best.x)
    s2 = float(res @ res) / max(1, n - m)
    try:
        sig = np.sqrt(np.abs(np.diag(np.linalg.inv(best.jac.T @ best.jac) * s2)))
    except np.linalg.LinAlgError:
        sig = np.full(m, math.nan)
    var = float(np.var(y_all))
    return Fit(time_constant_s=T, gain=K, cap_mps=None if math.isinf(c) else float(c),
               cap_fitted=fit_cap, time_constant_sigma_s=float(T * sig[0]),
               gain_sigma=float(sig[1]) if gain is None else gain[1],
               gain_from="fit" if gain is None else "steady",
               current_mps=(float(cur[0]), float(cur[1])) if fit_current else None,
               rms_residual_mps=math.sqrt(float(res @ res) / n),
               r_squared=1.0 - float(res @ res) / n / var if var > 0 else math.nan,
               samples=n, segments=len(segs), response=response)


def _solve(segs, dt, gain, cap0, limit, fit_current):
    """least_squares over log T_u [, K] [, cap from cap0, at most limit] [, current];
    ``cap0`` None: the cap is ``limit``, not fitted. Returns (result, unpack)."""
    from scipy.optimize import least_squares
    fit_gain, fit_cap = gain is None, cap0 is not None

    def unpack(p):
        T = math.exp(p[0])
        K, i = (p[1], 2) if fit_gain else (gain[0], 1)
        c = p[i] if fit_cap else limit
        cur = p[-2:] if fit_current else (0.0, 0.0)
        return T, K, c, cur

    def residuals(p):
        T, K, c, cur = unpack(p)
        res = []
        for u, y, psi in segs:
            y_hat = simulate(u, y[0], T, K, c, dt)
            if fit_current:
                y_hat = y_hat + np.cos(psi) * cur[0] + np.sin(psi) * cur[1]
            res.append(y - y_hat)
        return np.concatenate(res)

    x0 = ([1.0] if fit_gain else []) + ([cap0] if fit_cap else []) + ([0.0, 0.0] if fit_current else [])
    lo = ([0.2] if fit_gain else []) + ([0.05] if fit_cap else []) + ([-5.0, -5.0] if fit_current else [])
    hi = ([5.0] if fit_gain else []) + ([min(20.0, limit)] if fit_cap else []) \
        + ([5.0, 5.0] if fit_current else [])
    best = None
    for T0 in (0.3, 1.5, 8.0):     # a few starts: the cost is not convex in T_u
        r = least_squares(residuals, [math.log(T0)] + x0, bounds=([math.log(0.01)] + lo,
                                                                 [math.log(60.0)] + hi),
                          x_scale="jac")
        if best is None or r.cost < best.cost:
            best = r
    return best, unpack


# ---- our plant, in process ------------------------------------------------------------------

STAIRCASE_MPS = (0.4, 0.9, 1.25, 0.7, 1.5, 1.0, 0.3, 1.2, 0.8, 1.4, 0.6, 1.1)
STAIR_S = 15.0


def plant_segments(scenario: Path, vehicle: int | None, dt: float, overrides=()):
    """Our plant (the scenario's vehicle ``vehicle``) driven through STAIRCASE_MPS on a
    straight line from rest: one segment (commands, measured surge, heading)."""
    from runtime.config import load_scenario
    from runtime.signals import Setpoint
    from sil.vehicle.build import plant_node
    loaded = load_scenario(scenario, list(overrides))
    ids = [v.id for v in loaded.scenario.vehicles]
    vid = vehicle if vehicle is not None else ids[0]
    if vid not in ids:
        raise ValueError(f"--vehicle {vid}: not in {scenario} (vehicles {ids})")
    plant = plant_node(loaded, vid)
    steps = round(dt * loaded.scenario.run.plant_rate_hz)
    n = round(STAIR_S / dt)
    us, ys, ps = [], [], []
    for level in STAIRCASE_MPS:
        for _ in range(n):
            m = plant.measurement()
            us.append(level)
            ys.append(m.surge_mps)
            ps.append(m.heading_rad)
            for _ in range(steps):
                plant.step(Setpoint(plant.t_us, level, 0.0))
    return [(np.asarray(us), np.asarray(ys), np.asarray(ps))]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sources", nargs="*", type=Path, help="tlogs or run directories")
    ap.add_argument("--plant", type=Path, help="identify our plant of this scenario, in process")
    ap.add_argument("--set", action="append", default=[], dest="overrides",
                    help="--plant: a scenario override KEY=VALUE")
    ap.add_argument("--vehicle", type=int, help="the vehicle (MAVLink system) id")
    ap.add_argument("--response", choices=RESPONSES, default="heading")
    ap.add_argument("--cap", type=float, help="the cap [m/s], if known (WP_SPEED)")
    ap.add_argument("--fit-current", action="store_true",
                    help="fit a constant current with the response (ground velocity)")
    ap.add_argument("--dt", type=float, default=0.1, help="sampling grid [s] (0.1)")
    ap.add_argument("--json", type=Path, help="also write the result here")
    args = ap.parse_args(argv)
    if not (0.01 <= args.dt <= 1.0):
        ap.error(f"--dt {args.dt}: between 0.01 and 1 s")
    if args.cap is not None and not (0.0 < args.cap <= 20.0):
        ap.error(f"--cap {args.cap}: a speed in (0, 20] m/s")
    if bool(args.plant) == bool(args.sources):
        ap.error("give tlogs / run directories, or --plant SCENARIO (one of them)")
    try:
        if args.plant:
            segs, wp = plant_segments(args.plant, args.vehicle, args.dt, args.overrides), None
            response = "surge (our plant's measured water speed)"
        else:
            segs, wp = [], None
            for src in args.sources:
                for path in tlogs_of(src, args.vehicle):
                    series = read_tlog(path, args.vehicle, args.response)
                    segs += segments(series, args.dt)
                    wp = series.wp_speed if series.wp_speed is not None else wp
            response = args.response
        cap = args.cap if args.cap is not None else wp
        fit = identify(segs, args.dt, cap, args.fit_current, response)
    except (ValueError, OSError, ConfigError) as exc:
        print(f"identify_surge: {exc}", file=sys.stderr)
        return 2
    bound = (f"--cap {args.cap:g}" if args.cap is not None else f"WP_SPEED {wp:g} from the log"
             if wp is not None else None)
    cap_how = ("fitted: the commands went beyond what the boat held" + (f", below {bound}" if bound else "")
               if fit.cap_fitted else bound if bound else "not reached (no cap)")
    print(f"response: {fit.response}; {fit.samples} samples in {fit.segments} segment(s) of {args.dt:g} s")
    print(f"T_u  = {fit.time_constant_s:.3f} +- {fit.time_constant_sigma_s:.3f} s")
    how = "steady state of the held commands" if fit.gain_from == "steady" else "fitted"
    print(f"K    = {fit.gain:.4f} +- {fit.gain_sigma:.4f} ({how})")
    print(f"cap  = {'-' if fit.cap_mps is None else f'{fit.cap_mps:.3f} m/s'} ({cap_how})")
    if fit.current_mps is not None:
        print(f"current = ({fit.current_mps[0]:.3f}, {fit.current_mps[1]:.3f}) m/s (N, E)")
    print(f"residual RMS {fit.rms_residual_mps:.4f} m/s, R^2 = {fit.r_squared:.4f}")
    print(f"[[vehicles]] {fit.toml()}")
    if args.json:
        args.json.write_text(json.dumps(asdict(fit), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
