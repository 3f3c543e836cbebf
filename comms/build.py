"""The channel model of a scenario: topology, then seeded impairments per directed link,
or (``[channel] medium = "acoustic"``) the shared acoustic medium with the same seeded
stream per directed link."""
from __future__ import annotations

import numpy as np

from comms.acoustic_medium import AcousticMedium, AcousticSettings
from comms.channel import Channel
from comms.impairments import (BernoulliLoss, DistanceDelay, FixedDelay, GilbertElliottLoss,
                               Link, NoLoss, ScheduledDelay, TruncatedNormalDelay, UniformDelay)
from comms.routing import delivery_sets

STREAM_CHANNEL = 2  # random stream kind (sensor noise is 1), see sil.vehicle.build


def delay_model(cfg):
    if cfg.model == "fixed":
        return FixedDelay(cfg.value_s)
    if cfg.model == "uniform":
        return UniformDelay(cfg.low_s, cfg.high_s)
    if cfg.model == "truncated_normal":
        return TruncatedNormalDelay(cfg.mean_s, cfg.std_s, cfg.low_s, cfg.high_s)
    return DistanceDelay(cfg.base_s, cfg.sound_speed_mps)


def loss_model(cfg):
    if cfg.model == "bernoulli":
        return BernoulliLoss(cfg.p)
    if cfg.model == "gilbert_elliott":
        return GilbertElliottLoss(cfg.p_gb, cfg.p_bg, cfg.loss_good, cfg.loss_bad)
    return NoLoss()


def link_from(cfg, rng: np.random.Generator) -> Link:
    delay = (ScheduledDelay(tuple((p.from_s, delay_model(p.delay)) for p in cfg.delay_schedule))
             if cfg.delay_schedule else delay_model(cfg.delay))
    return Link(delay, loss_model(cfg.loss), rng, tuple(tuple(o) for o in cfg.outages),
                cfg.max_rate_hz)


def uses_distance(scn) -> bool:
    """The channel needs the plants' true positions (distance delays, the acoustic medium)."""
    if scn.channel.medium == "acoustic":
        return True
    cfgs = [scn.channel, *scn.channel.links]
    models = [c.delay.model for c in cfgs] + [p.delay.model for c in cfgs for p in c.delay_schedule]
    return "distance" in models


def effective_link(default, override):
    """A ``[[channel.links]]`` entry on top of the channel-wide defaults: only the keys
    the entry sets replace the default's (a delay_schedule also replaces delay)."""
    if override is None:
        return default
    keys = override.model_fields_set - {"src", "dst"}
    if "delay_schedule" in keys:
        keys.add("delay")
    if "delay" in keys and "delay_schedule" not in keys:
        keys.add("delay_schedule")  # an explicit delay replaces an inherited schedule
    return default.model_copy(update={k: getattr(override, k) for k in keys})


def link_rng(scn, src: int, dst: int) -> np.random.Generator:
    """The seeded random stream of the directed link src -> dst."""
    return np.random.default_rng(np.random.SeedSequence([scn.run.seed, STREAM_CHANNEL, src, dst]))


def acoustic_settings(cfg, vehicle_ids) -> AcousticSettings:
    """``[channel.acoustic]`` (runtime/config_acoustic.py) as the medium's settings."""
    return AcousticSettings(
        modem=cfg.profile(), mac=cfg.mac, order=tuple(cfg.order) or tuple(sorted(vehicle_ids)),
        slot_s=cfg.slot_s, guard_s=cfg.guard_s, encoding=cfg.encoding, capture=cfg.capture,
        spreading_k=cfg.spreading_k, shipping=cfg.shipping, wind_mps=cfg.wind_mps,
        sound_speed_mps=cfg.sound_speed_mps, capture_threshold_db=cfg.capture_threshold_db)


def channel_from_scenario(scn, positions=None) -> Channel:
    recipients = delivery_sets(scn.neighbours_of(), scn.coordination.estimator)
    if scn.channel.medium == "acoustic":
        ids = [v.id for v in scn.vehicles]
        rngs = {(src, dst): link_rng(scn, src, dst) for src, dsts in recipients.items()
                for dst in dsts}
        return AcousticMedium(recipients, ids, rngs, acoustic_settings(scn.channel.acoustic_cfg(), ids),
                              positions)
    overrides = {(l.src, l.dst): l for l in scn.channel.links}
    links = {}
    for src, dsts in recipients.items():
        for dst in dsts:
            links[(src, dst)] = link_from(effective_link(scn.channel, overrides.get((src, dst))),
                                          link_rng(scn, src, dst))
    return Channel(recipients, links, positions)
