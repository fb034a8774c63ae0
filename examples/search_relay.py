"""A search application's code beside each agent: a UAV that finds something tells its neighbours.

Run it in every agent (``couav agent --id uav1 ... --handler examples/search_relay.py:make``).
The ground (or the UAV's own detector, through the same call) reports a find to one UAV with
``await fleet.send_sync_msg("uav1", {"found": {"east": 12, "north": 40, "what": "person"}})``;
that UAV's handler keeps it and broadcasts it to every other agent (one put on
``couav/all/msg``); each one that hears it keeps it too and answers the finder directly
(``couav/<finder>/msg``), so the finder knows who has heard of its find. Any UAV can then be
asked what it knows: ``await fleet.send_sync_msg("uav3", {"ask": "finds"})``. An application can
tell every UAV at once with ``fleet.broadcast({"found": {...}})``.
"""

from __future__ import annotations

from couav.agent.handlers import AgentLink
from couav.errors import ValidationError
from couav.transport.schemas import SwarmMsg, SyncMsg


class SearchRelay:
    def __init__(self, link: AgentLink) -> None:
        self.link = link
        self.finds: dict[str, dict] = {}  # find id -> the find (east, north, what, by)
        self.heard_by: dict[str, set[str]] = {}  # my find's id -> the UAVs that heard it

    def _keep(self, find: dict, by: str) -> str:
        if not isinstance(find, dict) or not {"east", "north"} <= find.keys():
            raise ValidationError("a find needs east and north (m, in the fleet's frame)", "found")
        fid = str(find.get("id") or f"{by}-{len(self.finds) + 1}")
        self.finds.setdefault(fid, {**find, "id": fid, "by": by})
        return fid

    def on_sync_msg(self, msg: SyncMsg) -> dict:
        if "found" in msg.info:  # a find of this UAV: keep it, tell the others
            fid = self._keep(msg.info["found"], self.link.uav_id)
            self.heard_by.setdefault(fid, set())
            self.link.broadcast({"found": self.finds[fid]})
            return {"id": fid, "known": len(self.finds), "told": "all"}
        if msg.info.get("ask") == "finds":
            return {
                "finds": sorted(self.finds.values(), key=lambda f: f["id"]),
                "heard_by": {k: sorted(v) for k, v in self.heard_by.items()},
            }
        raise ValidationError(f"unknown request {sorted(msg.info)}: send found or ask", "info")

    def on_message(self, msg: SwarmMsg) -> None:
        if "found" in msg.info:  # a neighbour's find (or the ground's broadcast)
            find = msg.info["found"]
            fid = self._keep(find, str(find.get("by") or msg.sender))
            self.link.event("find_heard", f"heard of {fid} from {msg.sender}", find=fid)
            if find.get("by") == msg.sender:  # from the finder itself: tell it we know
                self.link.send(msg.sender, {"heard": fid})
        elif "heard" in msg.info:  # a neighbour has heard of my find
            self.heard_by.setdefault(str(msg.info["heard"]), set()).add(msg.sender)


def make(link: AgentLink) -> SearchRelay:
    return SearchRelay(link)
