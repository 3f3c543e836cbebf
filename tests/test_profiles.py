"""Vehicle profiles are registries: each name the scenario schema allows has an
autopilot side (autopilot/profiles/) and a plant face (sil/vehicle/faces/), and the two
registries name the same profiles."""
from __future__ import annotations

from typing import get_args

from autopilot.profiles import SIDES, side_for
from conftest import ROOT
from runtime.config import load_scenario
from runtime.config_fleet import VehicleCfg
from sil.vehicle.faces import FACES, face_for


def test_every_allowed_profile_has_a_side_and_a_face():
    allowed = set(get_args(VehicleCfg.model_fields["profile"].annotation))
    assert allowed == set(SIDES) == set(FACES)
    for name in allowed:
        assert side_for(name).__name__.lower().startswith(name)
        assert face_for(name).__name__.lower().startswith(name)


def test_faces_offer_every_hook_the_vehicle_calls():
    hooks = {"target", "on_target", "references", "check", "arm_refusal", "mode_refusal",
             "publish", "resend", "wp_speed", "telemetry_clock"}
    for face in FACES.values():
        assert hooks <= set(dir(face)), face
        assert isinstance(face.codec_stock, bool) and isinstance(face.companion_rates, dict)
    scn = load_scenario(ROOT / "configs" / "field" / "ardupilot-boats.toml").scenario
    for cls in SIDES.values():
        side = cls(scn)
        assert {"bring_up", "run_realtime", "keep", "state"} <= set(dir(side)), cls
        assert isinstance(side.keep, frozenset)
