"""Write the embedded demo faces to ``assets/demo_faces.npz`` (development tool, run once)."""

from pathlib import Path

import numpy as np

from facecore.demo import DEMO_ASSET, make_demo_faces
from facecore.reference import load_reference

if __name__ == "__main__":
    human, artistic = make_demo_faces(load_reference())
    target = Path(__file__).resolve().parents[1] / "assets" / DEMO_ASSET
    np.savez_compressed(target, human=human.astype(np.float32), artistic=artistic.astype(np.float32))
    print(f"wrote {target} ({target.stat().st_size / 1e3:.0f} kB)")
