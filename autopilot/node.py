"""The autopilot node of one vehicle: wiring only (inbox -> core laws -> outbox).

One ``step`` per control tick at the measurement's sim time t_k:
1. apply the gamma messages delivered by t_k (estimator resets),
2. compute e, v_tilde_d (eq. 13/15), v_d (eq. 3) and u_d (eq. 8/11) from the
   measurement and the observer state at t_k; this is the setpoint of tick k,
3. advance observer (eq. 6), gamma (eq. 7 or 10) and estimators (eq. 14) to t_k+1,
   (with the Kalman observer, its update with the measurement at t_k comes first,
   before step 2, and its prediction to t_k+1 here; with a surge model, the observer's
   surge over [t_k, t_k+1] is the model's, driven by this tick's u_d),
4. decide the broadcast of gamma(t_k+1), stamped t_k+1, so that with zero delay
   the neighbours apply it at t_k+1, exactly when the sender does.
The node reads time only from the measurements it is given.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.core.coordinator import CoordinationParams, Coordinator
from autopilot.core.kalman_observer import KalmanObserver, KalmanTuning
from autopilot.core.observer import (ObserverGains, SwayModel, current_in_body,
                                     initial_observer_state, observer_step)
from autopilot.core.outer_loop import (OuterLoopGains, gamma_accel_strategy2,
                                       gamma_rate_strategy1, position_error,
                                       speed_references)
from autopilot.core.paths import LanePath
from autopilot.core.surge_model import SurgeResponse, surge_step
from comms.messages import ACK, JOINED, LOST, STATE, GammaMessage
from runtime.signals import Measurement, setpoint_of


@dataclass(frozen=True)
class AutopilotConfig:
    vehicle_id: int
    lane: LanePath
    speed_profile: object        # v_bar_d(gamma): .speed(g), .dspeed_dgamma(g)
    strategy: int                # 1 (eqs. 7-8) or 2 (eqs. 10-11)
    outer: OuterLoopGains
    observer: ObserverGains
    sway_model: SwayModel
    coordination: CoordinationParams
    neighbours_of: dict          # vehicle id -> neighbour ids (the topology)
    gamma0: dict                 # vehicle id -> gamma_i(0), known to all at start
    dt_us: int                   # control period [us]
    kalman: KalmanTuning | None = None   # None: observer (6); else the Kalman filter
    control_position: str = "measured"   # or "estimate": e from the observer's position
    # None: the observer's surge is the measured one (eq. 6 as the paper has it); else
    # the surge predicted from the node's own u_d (autopilot/core/surge_model.py)
    surge_response: SurgeResponse | None = None


# resume(): the window around the undisturbed target, +-(30 m + 25 % of its travel)
RESUME_WINDOW_M, RESUME_WINDOW_FRACTION = 30.0, 0.25


class Telemetry:
    """What ``step`` reports each tick: a plain tuple with these fields (SI units):
    gamma [m], gamma_dot [m/s], v_tilde_d [m/s], u_d [m/s], r_d [rad/s], the target
    point x_d, y_d [m], the current estimate [m/s, inertial], the sway estimate [m/s],
    and 1 if a gamma message stamped this tick was sent."""

    FIELDS = ("gamma", "gamma_dot", "v_tilde_d", "u_d_mps", "r_d_rps", "target_x_m",
              "target_y_m", "vc_hat_x_mps", "vc_hat_y_mps", "v_hat_mps", "broadcast")


class AutopilotNode:
    def __init__(self, cfg: AutopilotConfig):
        self.cfg = cfg
        self.dt = cfg.dt_us * 1e-6
        self.coordinator = Coordinator(cfg.vehicle_id, cfg.neighbours_of, cfg.coordination,
                                       cfg.speed_profile, cfg.gamma0)
        self.gamma = float(cfg.gamma0[cfg.vehicle_id])
        self.gamma_dot = cfg.speed_profile.speed(self.gamma)  # Strategy II state
        self.est = None
        self.kalman = None if cfg.kalman is None else \
            KalmanObserver(cfg.kalman, cfg.sway_model, self.dt)
        self.seq = 0
        self.tick = None
        self.sent_stamp_us = -1   # stamp of the last gamma message sent
        self.broadcasts = 0
        self.estimates: list[tuple[int, float, float]] = []
        # surge model (cfg.surge_response): its state u_hat at t_k [m/s], and whether this
        # tick's setpoint reaches the vehicle (a stock boat's loop says, before the tick:
        # False while a person has it or it is not in GUIDED). Not commanded, the surge
        # model does not run: the observer takes the measured surge (a stock boat's
        # ground-velocity estimate holds the along-heading current, docs/observers.md)
        # and the model restarts from it once the setpoints reach the vehicle again.
        self.surge_hat: float | None = None
        self.commanding = True

    def on_message(self, msg: GammaMessage, t_now: float) -> None:
        c = self.coordinator
        if msg.kind == STATE and c.hears(msg.sender):
            c.receive_state(msg.sender, msg.seq, msg.t_send, msg.gamma, t_now)
        elif msg.kind == LOST:
            c.lose(msg.sender)
        elif msg.kind == JOINED:
            c.rejoined(msg.sender)
        elif msg.kind == ACK and msg.ack_sender == self.cfg.vehicle_id:
            c.receive_ack(msg.sender, msg.ack_seq, t_now, msg.gamma)

    def resume(self, meas: Measurement, seq: int) -> float:
        """Restarted mid-run (an autopilot process started again while its vehicle went
        on): the target is put back where the vehicle is, on its lane
        (``LanePath.nearest_gamma``: the nearest point within a window around where an
        undisturbed target would be at t_k, gamma_i(0) + v_bar_d t_k),
        Strategy II's gamma_dot at the speed profile's; the coordinator restarts its own
        estimates there and owes every neighbour its gamma (``Coordinator.resume``);
        sequence numbers go on after ``seq``, the last the fleet had from this vehicle.
        Returns the gamma."""
        cfg = self.cfg
        g0, t = float(cfg.gamma0[cfg.vehicle_id]), meas.t_us * 1e-6
        nominal = g0 + cfg.speed_profile.speed(g0) * t      # where an undisturbed target is
        window = RESUME_WINDOW_M + RESUME_WINDOW_FRACTION * abs(nominal - g0)
        self.gamma = cfg.lane.nearest_gamma(meas.x_m, meas.y_m, nominal - window, nominal + window)
        self.gamma_dot = cfg.speed_profile.speed(self.gamma)
        self.coordinator.resume(self.gamma)
        self.seq = max(self.seq, seq)
        return self.gamma

    def _outbox(self, t_next_us: int) -> list[GammaMessage]:
        """The gamma messages (stamped t_k+1) and "received" replies of this tick."""
        c, own, t_next = self.coordinator, self.cfg.vehicle_id, t_next_us * 1e-6
        outbox, sends = [], []
        for dst in c.sends_due(self.gamma, t_next_us // self.cfg.dt_us):
            self.seq += 1
            outbox.append(GammaMessage(own, self.seq, t_next, self.gamma, STATE, dst=dst))
            sends.append((dst, self.seq))
        if sends:
            c.commit_sends(sends, self.gamma, t_next)
            self.broadcasts += 1
            self.sent_stamp_us = t_next_us
        for dst, acked, t_update in c.take_replies():
            self.seq += 1   # a reply's value field carries when its sender updates [s]
            outbox.append(GammaMessage(own, self.seq, t_next, t_update, ACK, ack_sender=dst,
                                       ack_seq=acked, dst=dst))
        return outbox

    def step(self, meas: Measurement, inbox: list[GammaMessage]):
        """One control tick; returns (Setpoint, [GammaMessage], Telemetry).

        Ticks must advance; in real time a late measurement may skip one (the state
        then advances by one control period for that tick, as if it had not)."""
        cfg = self.cfg
        tick = meas.t_us // cfg.dt_us
        if self.tick is not None and tick <= self.tick:
            raise ValueError(f"vehicle {cfg.vehicle_id}: tick {tick} after {self.tick}: "
                             "time must advance")
        if self.tick is None or tick != self.tick + 1:
            self.surge_hat = None    # first tick, or ticks not run: the vehicle went on alone
        self.tick = tick
        kf = self.kalman
        if self.est is None:
            self.est = initial_observer_state(meas.x_m, meas.y_m) if kf is None \
                else kf.start(meas.x_m, meas.y_m)
        elif kf is not None:
            self.est = kf.correct(meas.x_m, meas.y_m)       # posterior at t_k
        t_now = meas.t_us * 1e-6
        self.coordinator.apply_due(t_now)
        if inbox:
            for msg in sorted(inbox, key=lambda m: (m.sender, m.seq)):
                self.on_message(msg, t_now)
        # both ends' link estimates at t_k, every update of t_k applied (for the
        # estimator-desync metric; a broadcast's sender resets at the end of tick k-1)
        self.estimates = self.coordinator.block_estimates()

        x, y, psi = meas.x_m, meas.y_m, meas.heading_rad
        x_d, y_d, dx, dy = cfg.lane.point_and_derivative(self.gamma)
        if cfg.control_position == "estimate":
            e = position_error(self.est[0], self.est[1], psi, x_d, y_d)
        else:
            e = position_error(x, y, psi, x_d, y_d)
        v_bar = cfg.speed_profile.speed(self.gamma)
        v_tilde = self.coordinator.correction(self.gamma)
        v_d = v_bar + v_tilde                                  # eq. (3)
        vc_body = current_in_body(self.est[2], self.est[3], psi)
        u_d, r_d = speed_references(e, psi, self.est[4], vc_body, (dx, dy), v_d, cfg.outer)
        telemetry = (self.gamma, self.gamma_dot if cfg.strategy == 2 else v_d,
                     v_tilde, u_d, r_d, x_d, y_d, self.est[2], self.est[3],
                     self.est[4], int(self.sent_stamp_us == meas.t_us))

        surge = meas.surge_mps if cfg.surge_response is None else self._surge(meas.surge_mps, u_d)
        if kf is None:
            self.est = observer_step(self.est, x, y, psi, surge, meas.yaw_rate_rps,
                                     cfg.observer, cfg.sway_model, self.dt)
        else:
            self.est = kf.predict(psi, surge, meas.yaw_rate_rps)  # prior at t_k+1
        if cfg.strategy == 1:
            self.gamma += self.dt * gamma_rate_strategy1(v_bar, v_tilde)
        else:
            accel = gamma_accel_strategy2(self.gamma_dot, v_bar,
                                          cfg.speed_profile.dspeed_dgamma(self.gamma),
                                          e, psi, (dx, dy), v_tilde, cfg.outer)
            self.gamma += self.dt * self.gamma_dot
            self.gamma_dot += self.dt * accel
        self.coordinator.advance(self.dt)
        outbox = self._outbox(meas.t_us + cfg.dt_us)
        return setpoint_of((meas.t_us, u_d, r_d)), outbox, telemetry

    def _surge(self, measured: float, u_d: float) -> float:
        """The observer's surge through the water over [t_k, t_k+1] [m/s]: the measured
        one, or with a surge model its prediction under this tick's u_d (started from the
        measured one at the first tick, after ticks not run and while not commanded).
        Called only with a surge model (cfg.surge_response); ``step`` takes the measured
        surge itself without one."""
        resp = self.cfg.surge_response
        if not (self.commanding and math.isfinite(u_d)):
            self.surge_hat = None
            return measured
        if self.surge_hat is None:   # (a non-finite sample never starts it: from rest)
            self.surge_hat = measured if math.isfinite(measured) else 0.0
        self.surge_hat, mean = surge_step(self.surge_hat, u_d, resp, self.dt)
        return mean
