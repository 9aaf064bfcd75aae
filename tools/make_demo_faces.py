"""Write the embedded demo faces and their textures to ``assets/`` (development tool, run once)."""

from pathlib import Path

import numpy as np
from PIL import Image

from facecore.demo import DEMO_ASSET, DEMO_TEXTURES, make_demo_faces, make_demo_textures
from facecore.reference import load_reference

if __name__ == "__main__":
    reference = load_reference()
    human, artistic = make_demo_faces(reference)
    folder = Path(__file__).resolve().parents[1] / "assets"
    np.savez_compressed(
        folder / DEMO_ASSET, human=human.astype(np.float32), artistic=artistic.astype(np.float32)
    )
    for name, texture in zip(DEMO_TEXTURES, make_demo_textures(reference, human, artistic)):
        Image.fromarray(texture).save(folder / name, optimize=True)
    for name in (DEMO_ASSET, *DEMO_TEXTURES):
        print(f"wrote {folder / name} ({(folder / name).stat().st_size / 1e3:.0f} kB)")
