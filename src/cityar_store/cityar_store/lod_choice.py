"""The LOD choice on the command line: ``--lod N``, each object drawn at its highest LOD up to N
(CityGML's 0–4); absent, each at its highest."""

from __future__ import annotations

import argparse

LODS = range(5)


def add_lod_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """``--lod N`` on ``parser``; ``what`` says what the choice applies to, for the help."""
    parser.add_argument(
        "--lod",
        type=int,
        choices=LODS,
        default=None,
        metavar="N",
        help=f"{what} at its highest LOD up to N (0-4; default: its highest)",
    )
