"""The bus options of ``hil run``, ``hil doctor`` (and, spelled alike, ``sim-plant``): as python-can's tools."""

from __future__ import annotations

import argparse

from hil.config import INTERFACES, Config, with_bus


def add_bus_options(p: argparse.ArgumentParser) -> None:
    """``-i -c -b --port`` as python-can's tools have them; each overrides the ``bus`` section."""
    p.add_argument("-i", "--interface", choices=INTERFACES, help="python-can interface (default: bus.interface)")
    p.add_argument("-c", "--channel", help="channel, e.g. can0 (default: bus.channel)")
    p.add_argument("-b", "--bitrate", type=float, help="bitrate [bit/s] (default: bus.bitrate)")
    p.add_argument("--port", type=int, help="UDP port of udp_multicast (default: bus.port)")


def bus_from_args(cfg: Config, args: argparse.Namespace) -> Config:
    return with_bus(cfg, interface=args.interface, channel=args.channel, bitrate=args.bitrate, port=args.port)
