"""Scenario section [channel]: what the router does to every message of a directed link
(delay models, schedule, loss models, outages, rate), defaults then per-link overrides;
or ``medium = "acoustic"``: a shared acoustic medium ([channel.acoustic])."""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from runtime.config_acoustic import AcousticCfg
from runtime.config_base import Section


class FixedDelayCfg(Section):
    model: Literal["fixed"] = "fixed"
    value_s: Annotated[float, Field(ge=0, le=600)] = 0.0


class UniformDelayCfg(Section):
    model: Literal["uniform"]
    low_s: Annotated[float, Field(ge=0, le=600)]
    high_s: Annotated[float, Field(ge=0, le=600)]

    @model_validator(mode="after")
    def _order(self):
        if self.high_s < self.low_s:
            raise ValueError(f"uniform delay: high_s = {self.high_s} must be >= low_s = {self.low_s}")
        return self


class TruncatedNormalDelayCfg(Section):
    model: Literal["truncated_normal"]
    mean_s: Annotated[float, Field(ge=0, le=600)]
    std_s: Annotated[float, Field(gt=0, le=600)]
    low_s: Annotated[float, Field(ge=0, le=600)] = 0.0
    high_s: Annotated[float, Field(ge=0, le=600)] = 600.0

    @model_validator(mode="after")
    def _order(self):
        if not self.low_s <= self.mean_s <= self.high_s:
            raise ValueError(f"truncated_normal delay: need low_s <= mean_s <= high_s, got "
                             f"{self.low_s} <= {self.mean_s} <= {self.high_s}")
        return self


class DistanceDelayCfg(Section):
    model: Literal["distance"]
    base_s: Annotated[float, Field(ge=0, le=600)] = 0.0       # modem latency
    sound_speed_mps: Annotated[float, Field(gt=100, le=2000)] = 1500.0


DelayCfg = Annotated[FixedDelayCfg | UniformDelayCfg | TruncatedNormalDelayCfg | DistanceDelayCfg,
                     Field(discriminator="model")]


class DelayPieceCfg(Section):
    from_s: Annotated[float, Field(ge=0)]
    delay: DelayCfg


class NoLossCfg(Section):
    model: Literal["none"] = "none"


class BernoulliLossCfg(Section):
    model: Literal["bernoulli"]
    p: Annotated[float, Field(ge=0, le=1)]


class GilbertElliottLossCfg(Section):
    model: Literal["gilbert_elliott"]
    p_gb: Annotated[float, Field(gt=0, le=1)]   # Good -> Bad per message
    p_bg: Annotated[float, Field(gt=0, le=1)]   # Bad -> Good per message
    loss_good: Annotated[float, Field(ge=0, le=1)] = 0.0
    loss_bad: Annotated[float, Field(ge=0, le=1)] = 1.0


LossCfg = Annotated[NoLossCfg | BernoulliLossCfg | GilbertElliottLossCfg,
                    Field(discriminator="model")]
Outage = Annotated[list[Annotated[float, Field(ge=0)]], Field(min_length=2, max_length=2)]


class LinkImpairmentsCfg(Section):
    """What the router does to every message on a directed link."""

    delay: DelayCfg = FixedDelayCfg()
    delay_schedule: list[DelayPieceCfg] = []   # if given: delay by time, replaces ``delay``
    loss: LossCfg = NoLossCfg()
    outages: list[Outage] = []                 # [[start_s, end_s], ...] nothing passes
    max_rate_hz: Annotated[float, Field(gt=0, le=1000)] | None = None

    @model_validator(mode="after")
    def _checks(self):
        if self.delay_schedule and self.delay_schedule[0].from_s != 0.0:
            raise ValueError("delay_schedule: the first piece must start at from_s = 0")
        starts = [p.from_s for p in self.delay_schedule]
        if starts != sorted(starts):
            raise ValueError(f"delay_schedule: from_s values {starts} must increase")
        for a, b in self.outages:
            if b <= a:
                raise ValueError(f"outages: [{a}, {b}] must end after it starts")
        return self


class LinkOverrideCfg(LinkImpairmentsCfg):
    src: Annotated[int, Field(ge=1, le=255)]
    dst: Annotated[int, Field(ge=1, le=255)]


class ChannelCfg(LinkImpairmentsCfg):
    """Defaults for every directed link, then per-link overrides (asymmetric links);
    or, with ``medium = "acoustic"``, the shared acoustic medium of ``acoustic``
    (runtime/config_acoustic.py; the per-link settings are refused then)."""

    links: list[LinkOverrideCfg] = []
    medium: Literal["links", "acoustic"] = "links"
    acoustic: AcousticCfg | None = None

    def acoustic_cfg(self) -> AcousticCfg:
        """The acoustic section (its defaults if absent)."""
        return self.acoustic if self.acoustic is not None else AcousticCfg()
