"""Paths anchored to the repository root, so that nothing depends on the working directory."""

from __future__ import annotations

from pathlib import Path

ROOT: Path = Path(__file__).resolve().parents[2]
DATA: Path = ROOT / "data"
FIGURES: Path = ROOT / "figures"
BUILD: Path = ROOT / "build"
NOTEBOOKS: Path = ROOT / "notebooks"
PAPER_DOMAIN: Path = DATA / "nuclear_plant.yaml"


def resolve(path: str | Path) -> Path:
    """Resolve a user path: absolute paths stay, relative ones are tried from the cwd, then the root."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p.resolve()
    return (ROOT / p).resolve()


def anchored(path: str | Path) -> Path:
    """A path relative to the repository root (absolute paths stay as they are)."""
    p = Path(path)
    return p if p.is_absolute() else ROOT / p
