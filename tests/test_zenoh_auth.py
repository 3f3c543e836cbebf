"""Every Zenoh session authenticates (user/password) and the router's
access control lets vehicle i put only on tx/<i> and read only rx/<i> (one session per
identity: tests/test_identity.py)."""
from __future__ import annotations

import time

import pytest
import zenoh

from comms.zenoh_auth import client_auth, generate, router_auth
from comms.zenoh_bus import RouterLink, VehicleLink
from comms.zenoh_keys import rx_key, tx_key
from comms.zenoh_session import BusConnectError
from comms.zenoh_settings import zenoh_config
from runtime.ports import free_port_base

FLEET = "authfleet"


@pytest.fixture
def star(tmp_path):
    generate(tmp_path / "cred", [1, 2])
    ep = f"tcp/127.0.0.1:{free_port_base([1, 2])}"
    router = RouterLink(FLEET, [ep], [1, 2], auth=router_auth(tmp_path / "cred", FLEET, [1, 2]))
    yield router, ep, tmp_path / "cred"
    router.close()


def _drain(link, seconds=1.0):
    out, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        out += link.receive(0.05)
    return out


def test_no_or_wrong_credentials_cannot_connect(star):
    _, ep, cred = star
    with pytest.raises(BusConnectError):
        VehicleLink(FLEET, 1, [ep], connect_timeout_s=1.5)
    wrong = {"transport/auth/usrpwd": {"user": "vehicle-1", "password": "guess"}}
    with pytest.raises(BusConnectError):
        VehicleLink(FLEET, 1, [ep], connect_timeout_s=1.5, auth=wrong)


def test_a_vehicle_puts_only_on_its_tx_and_reads_only_its_rx(star):
    router, ep, cred = star
    v1 = VehicleLink(FLEET, 1, [ep], auth=client_auth(cred, "vehicle-1"))
    v2 = VehicleLink(FLEET, 2, [ep], auth=client_auth(cred, "vehicle-2"))
    # vehicle 1's password used as vehicle 2 (its publisher is on tx/2, its subscriber on
    # rx/2), under a Zenoh id of its own: vehicle 1's is taken by v1
    password = {"transport/auth/usrpwd": client_auth(cred, "vehicle-1")["transport/auth/usrpwd"]}
    impostor = VehicleLink(FLEET, 2, [ep], auth=password)
    raw = zenoh.open(zenoh_config("client", connect=[ep], auth=password))
    own = v1._session           # vehicle 1's own session, its own identity: no more than v1
    try:
        assert router.wait_vehicles(10.0, [1, 2])
        time.sleep(0.3)
        v1.send(b"genuine-1")
        impostor.send(b"forged-as-2")
        for session in (raw, own):
            session.put(tx_key(FLEET, 2), b"raw-forged-as-2")
            session.put(rx_key(FLEET, 2), b"straight-to-rx-2")      # bypassing the router
        got = _drain(router)
        assert got == [(1, b"genuine-1")]
        assert router.dropped == {}   # denied at the router's ingress: seen, so counted, nowhere
        router.deliver(2, b"for-2")
        assert [p for p in _drain(v2)] == [b"for-2"]         # not "straight-to-rx-2"
        assert _drain(impostor, 0.5) == []                   # cannot read rx/2
        v2.send(b"genuine-2")
        assert _drain(router) == [(2, b"genuine-2")]
    finally:
        raw.close()
        for link in (v1, v2, impostor):
            link.close()


@pytest.mark.parametrize("content", [None, "", "vehicle-2:secret\n", "no colon here\n", "vehicle-1:\n"])
def test_a_bad_credentials_file_is_a_clear_error_that_never_shows_a_password(tmp_path, content):
    from comms.zenoh_auth import CredentialsError, credential
    if content is not None:
        (tmp_path / "vehicle-1.cred").write_text(content)
    with pytest.raises(CredentialsError) as err:
        credential(tmp_path, "vehicle-1")
    assert "vehicle-1.cred" in str(err.value) and "secret" not in str(err.value)


def test_generated_credentials_are_private_and_never_overwritten(tmp_path):
    generate(tmp_path / "c", [1, 2])
    before = (tmp_path / "c" / "users.txt").read_text()
    generate(tmp_path / "c", [1, 2])                        # a second node: same files
    assert (tmp_path / "c" / "users.txt").read_text() == before
    for p in (tmp_path / "c").iterdir():
        if p.is_file() and p.stat().st_size:
            assert p.stat().st_mode & 0o077 == 0
    with pytest.raises(Exception):
        router_auth(tmp_path / "missing", FLEET, [1, 2])


def test_generated_credentials_give_each_client_its_own_zid_and_the_acl_binds_it(tmp_path):
    from comms.zenoh_auth import access_control, client_users, zid
    generate(tmp_path / "c", [1, 2])
    zids = {u: zid(tmp_path / "c", u) for u in client_users([1, 2])}
    assert sorted(zids) == ["plant-1", "plant-2", "vehicle-1", "vehicle-2"]
    assert len(set(zids.values())) == 4
    assert all(len(z) == 32 and z[0] != "0" and int(z, 16) for z in zids.values())
    assert zid(tmp_path / "c", "router") is None                 # the router needs none
    assert client_auth(tmp_path / "c", "vehicle-1")["id"] == zids["vehicle-1"]
    acl = access_control(FLEET, [1, 2], {"vehicle-1": zids["vehicle-1"]})
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["vehicle-1"] == {"id": "vehicle-1", "usernames": ["vehicle-1"],
                                     "zids": [zids["vehicle-1"]]}
    assert subjects["vehicle-2"] == {"id": "vehicle-2", "usernames": ["vehicle-2"]}   # unbound
