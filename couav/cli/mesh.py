"""``couav mesh``: a field network in a box (network namespaces; needs root)."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

RUN_ENV = "COUAV_MESH_RUN"
"""The mesh that ``couav mesh up -- CMD`` runs CMD with: every ``couav mesh`` command in CMD
acts on it without ``--run``."""

FLAGS = {"uavs": "--uavs", "topology": "--topology", "rate": "--rate", "run": "--run"}


def register(sub) -> None:
    p = sub.add_parser(
        "mesh",
        help="rehearse a field network: one network namespace per UAV (needs root)",
        description="Each host (the ground station gs, uav1..uavN) gets its own network "
        "namespace with one mesh interface (mesh0); links are rate-capped veth pairs, hosts that "
        "are not neighbours reach each other through the hosts between (IP forwarding). Run "
        "couav in it with 'couav mesh exec HOST -- couav ...' and the deployment file that "
        "'up' prints.",
    )
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)

    up = verbs.add_parser("up", help="make a mesh; it lasts until Ctrl-C (or until CMD ends)")
    up.add_argument("--uavs", type=int, default=None, help="number of UAV hosts")
    up.add_argument(
        "--topology",
        default="line",
        help="full, star (every UAV linked to gs only), line (gs-uav1-uav2-...) or an edge list "
        "like gs-uav1,uav1-uav2,gs-uav2 (default line)",
    )
    up.add_argument("--rate", default=None, help="cap every link each way, e.g. 2mbit, 500kbit")
    up.add_argument("--run", default=None, help="the mesh's name (default: random)")
    up.add_argument(
        "cmd", nargs=argparse.REMAINDER, help="-- CMD ...: run CMD with the mesh up, then end it"
    )
    up.set_defaults(func=run_up)

    down = verbs.add_parser("down", help="remove a mesh (its namespaces, links and processes)")
    down.add_argument("--run", default=None)
    down.add_argument("--all", action="store_true", help="every mesh on this machine")
    down.set_defaults(func=run_down)

    for verb, hosts, what in (
        ("cut", 2, "take the link A-B down, silently (out of range)"),
        ("heal", 2, "bring the link A-B up again (no hosts: everything)"),
        ("isolate", 1, "take every link of HOST down"),
        ("rejoin", 1, "undo isolate"),
    ):
        v = verbs.add_parser(verb, help=what)
        v.add_argument("hosts", nargs="*" if verb == "heal" else hosts, metavar="HOST")
        v.add_argument("--run", default=None)
        v.set_defaults(func=run_fault, fault=verb)

    ex = verbs.add_parser("exec", help="run a command in HOST's network stack")
    ex.add_argument("host", metavar="HOST")
    ex.add_argument("--run", default=None)
    ex.add_argument("cmd", nargs=argparse.REMAINDER, help="-- CMD ...")
    ex.set_defaults(func=run_exec)

    show = verbs.add_parser("show", help="hosts, addresses, links, bytes sent on each")
    show.add_argument("--run", default=None)
    show.set_defaults(func=run_show)


def _attach(args):
    from couav.mesh import Mesh
    from couav.mesh.net import require_root

    require_root()
    return Mesh.attach(args.run or os.environ.get(RUN_ENV))


def _command(cmd: list[str]) -> list[str]:
    return cmd[1:] if cmd and cmd[0] == "--" else cmd


def run_up(args) -> int:
    from couav.mesh import Mesh, Topology
    from couav.mesh.net import require_root

    require_root()  # before the topology: the one line a user without root needs
    topology = Topology.build(args.topology, args.uavs)

    def end(signum, frame):  # SIGTERM and SIGHUP end the mesh like Ctrl-C
        raise KeyboardInterrupt

    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, end)
    cmd = _command(args.cmd)
    with Mesh.up(topology, rate=args.rate, run=args.run) as mesh:
        print(mesh.describe(), flush=True)
        print(f"couav mesh {mesh.run} up", flush=True)
        try:
            if cmd:
                return subprocess.call(cmd, env={**os.environ, RUN_ENV: mesh.run})
            print("Ctrl-C (or 'couav mesh down') ends it", flush=True)
            while mesh.deployment_file.exists():  # 'couav mesh down' elsewhere removes it
                time.sleep(0.5)
            return 0
        except KeyboardInterrupt:
            return 130
        finally:
            print(f"couav mesh {mesh.run}: down", file=sys.stderr, flush=True)


def run_down(args) -> int:
    from couav.mesh import Mesh
    from couav.mesh import state as mesh_state
    from couav.mesh.net import require_root

    require_root()
    if args.all:
        directory = mesh_state.state_dir()
        gone = []
        with mesh_state.locked(directory):
            for run in mesh_state.runs(directory):
                st = mesh_state.read(run, directory)
                if st is not None:
                    gone += mesh_state.remove(st, directory)
            gone += mesh_state.sweep(directory)
        print(f"removed {len(gone)} namespace(s)")
        return 0
    mesh = Mesh.attach(args.run or os.environ.get(RUN_ENV))
    gone = mesh.down()
    print(f"mesh {mesh.run}: removed {len(gone)} namespace(s)")
    return 0


def run_fault(args) -> int:
    from couav.errors import ValidationError

    mesh = _attach(args)
    hosts = args.hosts
    if args.fault == "cut":
        mesh.cut(*hosts)
    elif args.fault == "heal":
        if len(hosts) not in (0, 2):
            raise ValidationError("heal takes two hosts (a link) or none (everything)", "hosts")
        mesh.heal(*hosts)
    elif args.fault == "isolate":
        mesh.isolate(*hosts)
    else:
        mesh.rejoin(*hosts)
    down = ", ".join(f"{a}-{b}" for a, b in mesh.down_links()) or "none"
    print(f"mesh {mesh.run}: links down: {down}")
    return 0


def run_exec(args) -> int:
    from couav.errors import ValidationError

    cmd = _command(args.cmd)
    if not cmd:
        raise ValidationError("give the command after --, e.g. -- couav fleet status", "cmd")
    mesh = _attach(args)
    argv = mesh.argv(args.host, cmd)
    os.execvp(argv[0], argv)  # the command's own exit code, signals and terminal
    return 0  # pragma: no cover


def run_show(args) -> int:
    mesh = _attach(args)
    print(mesh.describe())
    for (a, b), n in sorted(mesh.link_bytes().items()):
        print(f"  {a} -> {b}: {n} bytes")
    return 0
