"""The real test heads: artist-made meshes from Debian game data and PyPI/npm packages, in their
own units, topology and materials, each with a hand-made landmark sidecar (``tests/heads/NAME``;
sources and licences in each folder's SOURCE.md, rebuilt by ``tools/heads_debian.py`` and
``tools/heads_registry.py``)."""

from pathlib import Path

FOLDER = Path(__file__).parent / "heads"
SUFFIXES = (".glb", ".gltf", ".obj", ".ply")
CREATURES = ("frankie", "snoutx10k", "lugaru_rabbit", "lugaru_wolf", "kivy_suzanne", "gsimone_suzanne",
             "panda3d_panda", "panda3d_panda_classic")
HUMANS = ("ufoai_soldier_m01", "ufoai_soldier_f09", "mediapipe_canonical", "menpo3d_james", "tvb_face")


def head_path(name: str) -> Path:
    """The mesh file of a test head."""
    for suffix in SUFFIXES:
        path = FOLDER / name / f"{name}{suffix}"
        if path.exists():
            return path
    raise FileNotFoundError(f"no mesh for test head {name} in {FOLDER / name}")


HEADS = tuple(name for name in CREATURES + HUMANS if (FOLDER / name / f"{name}.landmarks.json").exists())
