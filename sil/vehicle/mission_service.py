"""The mission protocol as ArduPilot serves it (docs/ground-stations.md, "Mission").

Item 0 is home: on download the vehicle's home (where it was first armed, as
HOME_POSITION says), and on upload the home's slot (its position is not used: the
vehicle keeps its own home), as ArduPilot, MAVProxy and QGroundControl number a
mission. Waypoints are stored as (lat_e7, lon_e7, altitude above home [m]) and served
in the relative-altitude frames (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT in MISSION_ITEM_INT,
GLOBAL_RELATIVE_ALT in the older MISSION_ITEM), which MAVSDK's mission API, MAVProxy
and QGroundControl read; an upload may use the absolute or relative global frames.
A download with no mission is home alone (count 1). Fences and rally points: none.

Wiring only: the upload's state is sil/vehicle/firmware/mission.py's; every answer
goes to the link the request came on; every refusal is counted (``server.refusals``).
"""
from __future__ import annotations

import math

from comms.mavlink_vehicle import (MISSION_FRAMES, MISSION_ITEM_WAYPOINT, MISSION_TYPE_MISSION,
                                   MissionRequest)

ALT_MAX_M = 10_000.0   # |altitude above home| of a waypoint, at most (the deepest sea: 11 km)


def serve_mission(server, link: str, req: MissionRequest, source) -> None:
    codec, store = server.codecs[link], server.mission
    if req.mission_type != MISSION_TYPE_MISSION:   # fences, rally points: none here
        if req.kind in ("list", "count"):
            return mission_ack(server, link, "unsupported", source, req.mission_type)
        server.refusals["mission"]["unsupported"] += 1
        return None
    count = max(1, len(store.items))               # home is always item 0
    if req.kind == "list":
        server.out[link].append(codec.mission_count(count, source))
    elif req.kind == "item":
        if req.seq == 0:
            lat, lon, _ = server.home_global()
            item = (lat, lon, 0.0)
        else:
            item = store.item(req.seq)
        if item is None:
            return mission_ack(server, link, "invalid_sequence", source)
        server.out[link].append(codec.mission_item(req.seq, count, *item, target=source,
                                                   legacy=req.legacy, relative=True))
    elif req.kind == "count":
        _reply(server, link, store.begin_upload(req.count, link, server.wall()), source)
    elif req.kind == "upload_item":
        _upload_item(server, link, req, source)
    elif req.kind == "clear":
        store.clear()
        mission_ack(server, link, "accepted", source)
    return None


def _upload_item(server, link: str, req: MissionRequest, source) -> None:
    store = server.mission
    frame, command, x, y, z = req.item
    if not store.uploading(link):
        server.refusals["mission"]["no_upload"] += 1
        return None
    altitude = MISSION_FRAMES.get(frame)
    if altitude is None or command != MISSION_ITEM_WAYPOINT:
        store.abort(link)
        mission_ack(server, link, "unsupported", source)
        return server.say(link, "warning", "Mission: only waypoints in a global frame")
    rel = z - server.home_global()[2] if altitude == "absolute" else z   # AMSL -> above home
    if not (math.isfinite(rel) and abs(rel) <= ALT_MAX_M and abs(x) <= 900_000_000
            and abs(y) <= 1_800_000_000):
        store.abort(link)
        mission_ack(server, link, "error", source)
        return server.say(link, "warning", f"Mission: item {req.seq} out of range")
    reply = store.upload_item(req.seq, (int(x), int(y), float(rel)), link, server.wall())
    if reply is not None:
        _reply(server, link, reply, source)
    return None


def mission_ack(server, link: str, result: str, source, mission_type: int = 0) -> None:
    if result != "accepted":
        server.refusals["mission"][result] += 1
    server.out[link].append(server.codecs[link].mission_ack(result, source, mission_type))


def _reply(server, link: str, reply, source) -> None:
    if reply.kind == "request":
        server.out[link].append(server.codecs[link].mission_request_int(reply.seq, source))
        return
    mission_ack(server, link, reply.result, source)
    if reply.result == "accepted":
        waypoints = max(0, len(server.mission.items) - 1)
        server.say(link, "info", f"Mission: home and {waypoints} waypoints stored")
