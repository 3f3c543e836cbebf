"""[channel] medium = "acoustic" and [channel.acoustic] at load (runtime/config_acoustic.py):
hostile values refused naming the key; the medium built from the scenario."""
from __future__ import annotations

import pytest

from comms.acoustic_medium import AcousticMedium
from comms.build import channel_from_scenario, uses_distance
from comms.channel import Channel
from conftest import ROOT
from runtime.config import load_scenario
from runtime.errors import ConfigError

TDMA = ROOT / "configs" / "examples" / "acoustic-tdma.toml"
ALOHA = ROOT / "configs" / "examples" / "acoustic-aloha.toml"
PAPER = ROOT / "configs" / "paper" / "strategy2-event.toml"


@pytest.mark.parametrize("item, key", [
    ("channel.acoustic.slot_s=nan", "slot_s"),
    ("channel.acoustic.slot_s=-4.0", "slot_s"),
    ("channel.acoustic.guard_s=-1.0", "guard_s"),
    ("channel.acoustic.slot_s=2.0", "channel.acoustic.slot_s"),        # frame + guard > slot
    ("channel.acoustic.order=[1, 2, 4]", "channel.acoustic.order"),   # unknown vehicle
    ("channel.acoustic.order=[1, 2]", "channel.acoustic.order"),      # one missing
    ("channel.acoustic.order=[1, 2, 2, 3]", "channel.acoustic.order"),
    ('channel.acoustic.modem="whale"', "channel.acoustic.modem"),
    ('channel.acoustic.mac="csma"', "mac"),
    ('channel.acoustic.encoding="full"', "channel.acoustic.encoding"),  # 36 B > 32 B frames
    ('channel.acoustic.capture="maybe"', "capture"),
    ("channel.acoustic.spreading_k=2.5", "spreading_k"),
    ("channel.acoustic.shipping=nan", "shipping"),
    ("channel.acoustic.wind_mps=31.0", "wind_mps"),
    ("channel.acoustic.sound_speed_mps=0.0", "sound_speed_mps"),
    ("channel.acoustic.bit_rate_bps=-80.0", "bit_rate_bps"),
    ("channel.acoustic.bit_rate_bps=20.0", "channel.acoustic.slot_s"),  # slower: no longer fits
    ("channel.delay.value_s=0.5", "delay"),                            # per-link: refused
    ('channel.medium="radio"', "medium"),
])
def test_hostile_acoustic_values_are_refused_naming_the_key(item, key):
    with pytest.raises(ConfigError) as exc:
        load_scenario(TDMA, [item])
    assert key in str(exc.value)


def test_an_acoustic_section_without_the_acoustic_medium_is_refused():
    with pytest.raises(ConfigError) as exc:
        load_scenario(TDMA, ['channel.medium="links"'])
    assert "channel.acoustic" in str(exc.value)


def test_the_examples_build_an_acoustic_medium_that_needs_truth():
    for path, mac in ((TDMA, "tdma"), (ALOHA, "aloha")):
        scn = load_scenario(path).scenario
        medium = channel_from_scenario(scn)
        assert isinstance(medium, AcousticMedium) and medium.cfg.mac == mac
        assert uses_distance(scn) and medium.min_delay_us() == 0
    fast = load_scenario(ALOHA, ['channel.acoustic.modem="s2c_r_18_34"',
                                 'channel.acoustic.encoding="full"',
                                 "channel.acoustic.source_level_db=170.0"]).scenario
    medium = channel_from_scenario(fast)
    assert medium.frame_bytes == 36 and medium.cfg.modem.source_level_db == 170.0


def test_the_links_medium_is_the_default_and_unchanged():
    scn = load_scenario(PAPER).scenario
    assert scn.channel.medium == "links" and scn.channel.acoustic is None
    channel = channel_from_scenario(scn)
    assert type(channel) is Channel and not uses_distance(scn)
