"""The mesh's plan, before anything is made: hosts, links, routes, rates, the deployment file."""

from __future__ import annotations

import tomllib

import pytest

from couav.errors import ValidationError
from couav.mesh import Topology, address, deployment_toml
from couav.mesh.net import parse_rate, tbf_line
from couav.transport.deployment import bus_config_from_dict


def test_a_line_reaches_the_far_end_only_through_every_host_between():
    t = Topology.build("line", 4)
    assert t.hosts == ("gs", "uav1", "uav2", "uav3", "uav4")
    assert t.links == (("gs", "uav1"), ("uav1", "uav2"), ("uav2", "uav3"), ("uav3", "uav4"))
    assert t.path("uav4", "gs") == ["uav4", "uav3", "uav2", "uav1", "gs"]
    assert t.hops("uav4", "gs") == 4 and t.hops("uav1", "gs") == 1
    assert t.routes("gs") == {"uav2": "uav1", "uav3": "uav1", "uav4": "uav1"}
    assert t.routes("uav2") == {"gs": "uav1", "uav4": "uav3"}  # neighbours need no route
    # cut in the middle: the far side is unreachable
    assert t.hops("gs", "uav4", down=[("uav3", "uav2")]) is None
    assert t.path("gs", "uav2", down=[("uav3", "uav2")]) == ["gs", "uav1", "uav2"]


def test_a_star_joins_the_uavs_through_the_ground_station_and_full_links_everyone():
    star = Topology.build("star", 3)
    assert star.links == (("gs", "uav1"), ("gs", "uav2"), ("gs", "uav3"))
    assert star.routes("uav1") == {"uav2": "gs", "uav3": "gs"}
    full = Topology.build("full", 3)
    assert len(full.links) == 6 and all(full.routes(h) == {} for h in full.hosts)
    assert full.neighbours("uav2") == ["gs", "uav1", "uav3"]


def test_an_edge_list_names_its_hosts_and_its_shortest_paths():
    ring = Topology.build("gs-uav1, uav1-uav2, uav2-uav3, uav3-gs")
    assert ring.kind == "edges" and ring.hosts == ("gs", "uav1", "uav2", "uav3")
    assert ring.hops("gs", "uav2") == 2
    assert ring.routes("gs") == {"uav2": "uav1"}
    assert ring.path("gs", "uav1", down=[("gs", "uav1")]) == ["gs", "uav3", "uav2", "uav1"]
    assert Topology.build("uav2-gs", 1).links == (("gs", "uav2"),)


@pytest.mark.parametrize(
    ("text", "uavs", "path", "words"),
    [
        ("gs-uav1,uav1-drone", None, "topology[1]", "'drone' is not a host"),
        ("gs-uav1,uav1", None, "topology[1]", "not a link like gs-uav1"),
        ("gs-uav1,uav1-gs", None, "topology[1]", "given twice"),
        ("uav1-uav1,gs-uav1", None, "topology[0]", "links a host to itself"),
        ("uav1-uav2", None, "topology", "no link reaches the ground station"),
        ("gs-uav1,uav2-uav3", None, "topology", "uav2, uav3 cannot reach gs"),
        ("gs-uav1", 3, "uavs", "names 1 UAVs, --uavs says 3"),
        ("line", 0, "uavs", "must be >= 1"),
        ("line", None, "uavs", "a line mesh needs its number of UAVs"),
        ("star", 2.5, "uavs", "whole number"),
        ("", None, "topology", "full, star, line or an edge list"),
        ("ring", 3, "topology", "'ring' is not full, star, line or an edge list"),
        ("gs-uav251", None, "topology[0]", "is not a host"),
    ],
)
def test_a_bad_topology_names_what_is_wrong(text, uavs, path, words):
    with pytest.raises(ValidationError) as e:
        Topology.build(text, uavs)
    assert e.value.path == path and words in str(e.value), str(e.value)


def test_addresses_say_which_uav_a_packet_came_from():
    assert address("uav7") == "10.42.0.7" and address("gs") == "10.42.0.254"
    with pytest.raises(ValidationError):
        address("uav0")


def test_rates_are_bits_per_second_and_the_bucket_holds_two_frames_at_least():
    assert parse_rate("2mbit") == 2_000_000 and parse_rate("500kbit") == 500_000
    assert parse_rate("1.5Mbit") == 1_500_000 and parse_rate(None) is None
    for bad in ("2mbps", "fast", "2 mb", "-1mbit"):
        with pytest.raises(ValidationError, match="not a rate like 2mbit"):
            parse_rate(bad)
    with pytest.raises(ValidationError, match="between 8kbit and 10gbit"):
        parse_rate("1kbit")
    assert tbf_line("p-uav1", 2_000_000).endswith("rate 2000000bit burst 3028 latency 200ms")
    assert "burst 125000 " in tbf_line("p-uav1", 100_000_000)  # 10 ms at 100 Mbit/s


def test_the_mesh_deployment_scouts_by_multicast_on_the_mesh_interface_only():
    config = bus_config_from_dict(tomllib.loads(deployment_toml()))
    assert config.mode == "peer" and config.rendezvous is None and config.gossip
    assert config.multicast and config.multicast_interface == "mesh0"
    assert config.listen == ("tcp/0.0.0.0:0#iface=mesh0",) and config.connect == ()
    zenoh = config.to_zenoh()
    assert zenoh["scouting"]["multicast"] == {"enabled": True, "interface": "mesh0"}
    assert zenoh["transport"]["link"]["tx"]["lease"] == 3000
