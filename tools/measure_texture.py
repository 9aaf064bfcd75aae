"""Choose the texture space's working resolution by measurement (docs/method.md: "Working resolution (measured)").

For each resolution: build the texture space from N generated skins, then project 10 held-out
generated textures and report the mean abs error in V of their reconstruction (after matching the
mean, which the gradient domain does not carry), at the working resolution and upsampled to 1024²,
with the build time and the texture space's size.

    python tools/measure_texture.py N RES [RES ...]     (e.g. 400 128 256)
"""

import json
import sys
import time

import numpy as np

from facecore.dataset import DATASET_SEED, HELD_OUT_SEED_BASE, held_out_human, sample_humans
from facecore.model import STORAGE
from facecore.reference import load_reference
from facecore.skin import dataset_tones, skin_texture, texture_seed
from facecore.texture import fit_texture_space
from facecore.uvlayout import TexelMap, full_map, upsample

HELD_OUT = 10


def main(n_faces, resolutions):
    reference = load_reference()
    faces = sample_humans(reference, n_faces)
    layout = full_map()
    held = [
        skin_texture(
            held_out_human(reference, i), reference.landmarks, layout, texture_seed(i, HELD_OUT_SEED_BASE)
        )[0]
        for i in range(HELD_OUT)
    ]
    results = []
    for resolution in resolutions:
        started = time.perf_counter()
        tones = dataset_tones(faces, [texture_seed(i, DATASET_SEED) for i in range(n_faces)], resolution)
        generated = time.perf_counter() - started
        work_map = TexelMap.of(reference.uv, reference.faces, resolution)
        space, _, _ = fit_texture_space(tones, work_map, min(99, n_faces - 1))
        built = time.perf_counter() - started
        work_errors, full_errors = [], []
        for texture in held:
            split = space.split(texture)
            change = np.einsum("k,kcm->cm", space.project(split.tone), space.images.astype(np.float64))
            value = space.average[1] + change[1]
            value += (split.tone[1] - value).mean()
            work_errors.append(np.abs(value - split.tone[1]).mean() * 255)
            full = upsample(space.tone_image(value[None])[0])
            full_errors.append(np.abs(full - split.value)[layout.mask].mean() * 255)
        size_mb = space.images.size * np.dtype(STORAGE["images"]).itemsize / 1e6  # as the cache stores it
        share = float(space.eigenvalues[:10].sum() / space.eigenvalues.sum())
        result = dict(
            faces=n_faces,
            resolution=resolution,
            generate_s=generated,
            build_s=built,
            size_mb=size_mb,
            v_error_work=float(np.mean(work_errors)),
            v_error_full=float(np.mean(full_errors)),
            first10_share=share,
        )
        results.append(result)
        print(
            f"N={n_faces} R={resolution:4d}: build {built:5.1f} s (textures {generated:.1f} s), {size_mb:5.0f} MB, "
            f"held-out V error {result['v_error_work']:.2f}/255 at {resolution}², {result['v_error_full']:.2f}/255 "
            f"at 1024²; first 10 components {100 * share:.0f} %",
            flush=True,
        )
    print(json.dumps(results))


if __name__ == "__main__":
    main(int(sys.argv[1]), [int(r) for r in sys.argv[2:]] or [128, 256])
