"""The packaged URDF files and the generator that writes them (``sata urdf write-assets | check``)."""

from __future__ import annotations

from pathlib import Path

from sata.robot.constants import bimanual_urdf_path, hand_urdf_path
from sata.robot.description import build_bimanual_urdf, build_hand_urdf
from sata.utils.io import atomic_write_text


def generated_assets() -> dict[str, str]:
    """File name -> URDF text, as the generator writes them today."""
    return {
        hand_urdf_path("right").name: build_hand_urdf("right"),
        hand_urdf_path("left").name: build_hand_urdf("left"),
        bimanual_urdf_path().name: build_bimanual_urdf(),
    }


def _asset_dir() -> Path:
    return hand_urdf_path("right").parent


def write_assets() -> list[Path]:
    return [atomic_write_text(_asset_dir() / name, text) for name, text in generated_assets().items()]


def stale_assets() -> list[Path]:
    """Packaged files whose text differs from the generator's output (or that are missing)."""
    out = []
    for name, text in generated_assets().items():
        path = _asset_dir() / name
        if not path.is_file() or path.read_text() != text:
            out.append(path)
    return out
