"""Scenario section [channel.acoustic]: the acoustic medium (docs/channel.md "Acoustic
medium"): the modem, medium access (TDMA / ALOHA), frames, capture and the ambient
noise. Read with ``[channel] medium = "acoustic"``; comms/acoustic_medium.py applies it."""
from __future__ import annotations

import dataclasses
from typing import Annotated, Literal

from pydantic import Field, model_validator

from comms.modem_profiles import MODEMS, ModemProfile, modem
from runtime.config_base import Section

# the size [bytes] of every frame of each encoding (comms/acoustic_frames.py checks it)
FRAME_BYTES = {"compact": 18, "full": 36}
VehicleId = Annotated[int, Field(ge=1, le=255)]


class AcousticCfg(Section):
    modem: str = "micromodem_fsk"            # a name of comms/modem_profiles.py MODEMS
    mac: Literal["tdma", "aloha"] = "tdma"
    slot_s: Annotated[float, Field(gt=0, le=3600)] = 4.0     # TDMA slot
    guard_s: Annotated[float, Field(ge=0, le=3600)] = 1.0    # TDMA: slot time left unused
    order: list[VehicleId] = []              # TDMA slot owners of one cycle ([]: ids sorted)
    encoding: Literal["compact", "full"] = "compact"
    capture: Literal["sinr", "none"] = "sinr"
    # capture = "sinr": an overlapped frame below this SINR [dB, in band] is lost (ns-3 UAN
    # UanPhyPerGenDefault's Threshold, 8 dB); above it, the SINR draw decides
    capture_threshold_db: Annotated[float, Field(ge=-20, le=60)] = 8.0
    spreading_k: Annotated[float, Field(ge=1, le=2)] = 1.5   # 1 cylindrical .. 2 spherical
    shipping: Annotated[float, Field(ge=0, le=1)] = 0.5      # shipping activity
    wind_mps: Annotated[float, Field(ge=0, le=30)] = 0.0
    sound_speed_mps: Annotated[float, Field(gt=100, le=2000)] = 1500.0
    source_level_db: Annotated[float, Field(ge=100, le=240)] | None = None   # dB re µPa @ 1 m
    bit_rate_bps: Annotated[float, Field(gt=0, le=1e6)] | None = None

    def profile(self) -> ModemProfile:
        """The modem's profile with this section's overrides applied."""
        base = modem(self.modem)
        updates = {k: v for k, v in (("source_level_db", self.source_level_db),
                                     ("bit_rate_bps", self.bit_rate_bps)) if v is not None}
        return dataclasses.replace(base, **updates)

    @model_validator(mode="after")
    def _checks(self):
        if self.modem not in MODEMS:
            raise ValueError(f"channel.acoustic.modem = {self.modem!r}: allowed names are "
                             f"{sorted(MODEMS)}")
        m = self.profile()
        size = FRAME_BYTES[self.encoding]
        if size > m.max_frame_bytes:
            raise ValueError(f"channel.acoustic.encoding = {self.encoding!r}: its {size}-byte "
                             f"frames exceed the {m.max_frame_bytes}-byte frames of modem "
                             f"{self.modem!r} (use encoding = 'compact')")
        air = m.airtime_s(size)
        if self.mac == "tdma" and air + self.guard_s > self.slot_s:
            raise ValueError(f"channel.acoustic.slot_s = {self.slot_s}: a frame's airtime "
                             f"({air:.3f} s: {size} bytes on {self.modem!r}) plus "
                             f"channel.acoustic.guard_s = {self.guard_s} must fit in the slot "
                             f"(need slot_s >= {air + self.guard_s:.3f})")
        return self


def check_acoustic(channel, vehicle_ids) -> None:
    """The checks that need the fleet: per-link settings other than their defaults
    refused with the acoustic medium,
    the acoustic section refused without it, a TDMA order naming each vehicle once."""
    if channel.medium == "links":
        if channel.acoustic is not None:
            raise ValueError("[channel.acoustic] is set but channel.medium = 'links': set "
                             "channel.medium = 'acoustic' or remove the section")
        return
    fields = type(channel).model_fields   # a resolved file repeats the defaults: those pass
    per_link = [k for k in ("delay", "delay_schedule", "loss", "outages", "max_rate_hz", "links")
                if getattr(channel, k) != fields[k].get_default(call_default_factory=True)]
    if per_link:
        raise ValueError(f"channel.medium = 'acoustic': the per-link settings {per_link} do not "
                         "apply (the acoustic medium decides delays and losses); remove them")
    order = (channel.acoustic or AcousticCfg()).order
    if order:
        ids = sorted(vehicle_ids)
        strangers = sorted(set(order) - set(ids))
        missing = sorted(set(ids) - set(order))
        twice = sorted({i for i in order if order.count(i) > 1})
        if strangers or missing or twice:
            raise ValueError(f"channel.acoustic.order = {order}: must name every vehicle of "
                             f"{ids} exactly once (unknown: {strangers}, missing: {missing}, "
                             f"repeated: {twice})")
