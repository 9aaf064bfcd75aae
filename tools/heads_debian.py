#!/usr/bin/env python3
"""Build the artist-made test heads that come from Debian game-data packages.

Each head is taken from a package in Debian's main archive (free licences
only), converted -- where the game ships its own binary format -- to a plain
Wavefront OBJ + MTL + textures, cropped above a neck plane when the model is a
full body, and written to ``tests/heads/<name>/<name>.obj``.

What the conversion keeps, for every format:

* the artist's vertex coordinates, untouched (no rescaling, no re-centring, no
  axis swap): the OBJ is in the model's own units and axes;
* the artist's triangles (the crop keeps whole triangles whose three corners
  lie on the head side of the neck plane; nothing is re-meshed or merged);
* the UVs exactly as the format stores them (per-vertex formats stay split at
  UV seams; per-corner formats are written with per-corner ``vt``);
* one OBJ material per source material, with its colour texture beside the
  OBJ (downscaled to at most 1024 px with Pillow when larger).

Only the winding may be flipped (IQM stores clockwise triangles) so that the
OBJ's counter-clockwise faces agree with the artist's vertex normals, and the
V texture coordinate is flipped where the source uses a top-left origin.

Usage::

    python tools/heads_debian.py            # all heads
    python tools/heads_debian.py frankie    # some heads
    python tools/heads_debian.py --list

Downloads go to ``~/.cache/embody-heads`` (``apt-get download``; run
``apt-get update`` once first).  Re-running gives byte-identical files.
"""

from __future__ import annotations

import argparse
import glob
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "tests", "heads")
CACHE = os.path.expanduser(os.environ.get("EMBODY_HEADS_CACHE", "~/.cache/embody-heads"))
MAX_TEX = 1024

# package -> version the heads were made from (pinned so re-runs agree)
PACKAGES = {
    "cube2-data": "1.3-1",
    "lugaru-data": "1.2-6",
    "ufoai-data": "2.5-2",
}


# ----------------------------------------------------------------- packages
def package_root(pkg: str) -> str:
    """Download (once) and extract (once) a Debian package; return its root."""
    ver = PACKAGES[pkg]
    debs = os.path.join(CACHE, "debs")
    dest = os.path.join(CACHE, "x", pkg)
    stamp = os.path.join(dest, ".extracted-" + ver)
    if os.path.exists(stamp):
        return dest
    os.makedirs(debs, exist_ok=True)
    found = glob.glob(os.path.join(debs, f"{pkg}_*.deb"))
    want = [f for f in found if f"_{ver.split(':')[-1]}_" in os.path.basename(f)]
    if not want:
        print(f"apt-get download {pkg}={ver}", file=sys.stderr)
        r = subprocess.run(["apt-get", "download", f"{pkg}={ver}"], cwd=debs)
        if r.returncode:
            print(f"  pinned version not available; trying the current {pkg}", file=sys.stderr)
            subprocess.run(["apt-get", "download", pkg], cwd=debs, check=True)
        found = glob.glob(os.path.join(debs, f"{pkg}_*.deb"))
        want = [f for f in found if f"_{ver.split(':')[-1]}_" in os.path.basename(f)] or found
    shutil.rmtree(dest, ignore_errors=True)
    os.makedirs(dest)
    subprocess.run(["dpkg", "-x", sorted(want)[-1], dest], check=True)
    open(stamp, "w").close()
    return dest


# -------------------------------------------------------------- OBJ writing
class Part:
    """One material's triangles.  fv/ft/fn: (n,3) int arrays into V/VT/VN."""

    def __init__(self, material, fv, ft=None, fn=None):
        self.material = material
        self.fv = np.asarray(fv, np.int64).reshape(-1, 3)
        self.ft = None if ft is None else np.asarray(ft, np.int64).reshape(-1, 3)
        self.fn = None if fn is None else np.asarray(fn, np.int64).reshape(-1, 3)


def crop(parts, V, keep_vertex):
    """Keep whole triangles whose three corners pass keep_vertex (bool per V)."""
    out = []
    for p in parts:
        m = keep_vertex[p.fv].all(1)
        if m.any():
            out.append(
                Part(
                    p.material, p.fv[m], None if p.ft is None else p.ft[m], None if p.fn is None else p.fn[m]
                )
            )
    return out


def _compact(parts, attr, n):
    used = np.zeros(n, bool)
    for p in parts:
        a = getattr(p, attr)
        if a is not None:
            used[a.ravel()] = True
    remap = np.cumsum(used) - 1
    for p in parts:
        a = getattr(p, attr)
        if a is not None:
            setattr(p, attr, remap[a])
    return used


def fmt(x):
    return f"{x:.9g}"


def write_texture(src, dst_dir, name=None):
    """Copy a texture beside the OBJ; downscale to MAX_TEX if larger."""
    name = name or os.path.basename(src)
    dst = os.path.join(dst_dir, name)
    im = Image.open(src)
    note = None
    if max(im.size) > MAX_TEX or os.path.splitext(name)[1].lower() != os.path.splitext(src)[1].lower():
        if max(im.size) > MAX_TEX:
            s = MAX_TEX / max(im.size)
            note = f"downscaled from {im.size[0]}x{im.size[1]}"
            im = im.resize((max(1, round(im.size[0] * s)), max(1, round(im.size[1] * s))), Image.LANCZOS)
        if dst.lower().endswith((".jpg", ".jpeg")):
            im.convert("RGB").save(dst, quality=92)
        else:
            im.save(dst, optimize=True)
    else:
        shutil.copyfile(src, dst)
    return name, note


def write_obj(name, V, VT, VN, parts, materials, header, out_dir=None):
    """Write <name>.obj + <name>.mtl.  materials: {mat: dict(map_Kd=..., Kd=...)}."""
    out_dir = out_dir or os.path.join(OUT, name)
    os.makedirs(out_dir, exist_ok=True)
    V = np.asarray(V, np.float64)
    usedv = _compact(parts, "fv", len(V))
    usedt = _compact(parts, "ft", len(VT)) if VT is not None else None
    usedn = _compact(parts, "fn", len(VN)) if VN is not None else None
    lines = [f"# {line}" for line in header.splitlines()]
    lines.append(f"mtllib {name}.mtl")
    lines += ["v {} {} {}".format(*tuple(map(fmt, v))) for v in V[usedv]]
    if VT is not None:
        lines += ["vt {} {}".format(*tuple(map(fmt, t))) for t in np.asarray(VT, np.float64)[usedt]]
    if VN is not None:
        lines += ["vn {} {} {}".format(*tuple(map(fmt, n))) for n in np.asarray(VN, np.float64)[usedn]]
    for p in parts:
        lines.append(f"g {p.material}")
        lines.append(f"usemtl {p.material}")
        for i in range(len(p.fv)):
            c = []
            for k in range(3):
                s = str(p.fv[i, k] + 1)
                if p.ft is not None or p.fn is not None:
                    s += "/" + ("" if p.ft is None else str(p.ft[i, k] + 1))
                if p.fn is not None:
                    s += "/" + str(p.fn[i, k] + 1)
                c.append(s)
            lines.append("f " + " ".join(c))
    with open(os.path.join(out_dir, name + ".obj"), "w", newline="\n") as f:
        f.write("\n".join(lines) + "\n")
    ml = []
    for m in [p.material for p in parts]:
        d = materials.get(m, {})
        ml += [f"newmtl {m}", "Ka 0 0 0", "Kd {}".format(d.get("Kd", "1 1 1")), "Ks 0 0 0", "d 1", "illum 1"]
        if d.get("map_Kd"):
            ml.append(f"map_Kd {d['map_Kd']}")
        ml.append("")
    with open(os.path.join(out_dir, name + ".mtl"), "w", newline="\n") as f:
        f.write("\n".join(ml))
    nt = sum(len(p.fv) for p in parts)
    return dict(
        vertices=int(usedv.sum()),
        uvs=0 if usedt is None else int(usedt.sum()),
        triangles=nt,
        materials=len(parts),
    )


def clean_dir(name):
    d = os.path.join(OUT, name)
    os.makedirs(d, exist_ok=True)
    for f in os.listdir(d):
        # keep the hand-made files: landmarks, SOURCE notes, check renders
        if f.endswith((".landmarks.json",)) or f in ("SOURCE.md", "check.png"):
            continue
        os.remove(os.path.join(d, f))
    return d


# ------------------------------------------------------------------- IQM
_IQM_FMT = {0: "i1", 1: "u1", 2: "<i2", 3: "<u2", 4: "<i4", 5: "<u4", 6: "<f2", 7: "<f4", 8: "<f8"}


def read_iqm(path):
    """Inter-Quake Model v2: bind-pose mesh (positions, uv, normals, meshes)."""
    b = Path(path).read_bytes()
    assert b[:16] == b"INTERQUAKEMODEL\0", path
    keys = [
        "version",
        "filesize",
        "flags",
        "num_text",
        "ofs_text",
        "num_meshes",
        "ofs_meshes",
        "num_vertexarrays",
        "num_vertexes",
        "ofs_vertexarrays",
        "num_triangles",
        "ofs_triangles",
        "ofs_adjacency",
        "num_joints",
        "ofs_joints",
        "num_poses",
        "ofs_poses",
        "num_anims",
        "ofs_anims",
        "num_frames",
        "num_framechannels",
        "ofs_frames",
        "ofs_bounds",
        "num_comment",
        "ofs_comment",
        "num_extensions",
        "ofs_extensions",
    ]
    H = dict(zip(keys, struct.unpack_from("<27I", b, 16)))
    assert H["version"] == 2
    text = b[H["ofs_text"] : H["ofs_text"] + H["num_text"]]

    def s(o):
        return text[o : text.index(b"\0", o)].decode()

    meshes = []
    for i in range(H["num_meshes"]):
        n, m, _fv, nv, ft, nt = struct.unpack_from("<6I", b, H["ofs_meshes"] + 24 * i)
        meshes.append(dict(name=s(n), material=s(m), first_triangle=ft, num_triangles=nt))
    nv = H["num_vertexes"]
    arrays = {}
    for i in range(H["num_vertexarrays"]):
        t, _fl, fm, sz, of = struct.unpack_from("<5I", b, H["ofs_vertexarrays"] + 20 * i)
        arrays[t] = np.frombuffer(b, _IQM_FMT[fm], nv * sz, of).reshape(nv, sz)
    tris = np.frombuffer(b, "<u4", 3 * H["num_triangles"], H["ofs_triangles"]).reshape(-1, 3)
    return meshes, arrays, tris


def iqm_head(name, pkg, rel, textures, keep, header_extra="", drop=()):
    """textures: {iqm mesh name: texture file (relative to the model dir)}."""
    root = package_root(pkg)
    path = os.path.join(root, rel)
    meshes, A, tris = read_iqm(path)
    V = A[0].astype(np.float64)
    VT = A[1].astype(np.float64).copy()
    VT[:, 1] = 1.0 - VT[:, 1]  # IQM: origin top-left; OBJ: bottom-left
    VN = A[2].astype(np.float64)
    tris = tris[:, [0, 2, 1]].astype(np.int64)  # IQM is clockwise; OBJ counter-clockwise
    parts = [
        Part(m["name"], tris[m["first_triangle"] : m["first_triangle"] + m["num_triangles"]])
        for m in meshes
        if m["name"] not in drop
    ]
    for p in parts:
        p.ft = p.fv.copy()
        p.fn = p.fv.copy()
    parts = crop(parts, V, keep(V))
    d = clean_dir(name)
    mats, notes = {}, []
    used = {p.material for p in parts}
    for mesh, tex in textures.items():
        if mesh not in used:
            continue
        t, note = write_texture(os.path.join(os.path.dirname(path), tex), d)
        mats[mesh] = dict(map_Kd=t)
        if note:
            notes.append(f"{t}: {note}")
    hdr = (
        f"{name}: head cut from {pkg} {PACKAGES[pkg]} /{rel}\n"
        f"converted from IQM (bind pose) by tools/heads_debian.py; coordinates as in the IQM file\n"
        + header_extra
    )
    st = write_obj(name, V, VT, VN, [p for p in parts], mats, hdr)
    st["notes"] = notes
    return st


def head_frankie():
    # Frankie the flying squirrel (Yo Frankie!), Z up, faces -Y, model units
    # are Blender units (the Cube 2 cfg scales by 6500 %).
    return iqm_head(
        "frankie",
        "cube2-data",
        "usr/share/games/cube2/packages/models/frankie/Frankie.iqm",
        {"Body": "flyingsquirrel_skin_col.jpg"},
        drop=("Tail",),
        keep=lambda V: (V[:, 2] > NECK["frankie"]) & (np.abs(V[:, 0]) < 0.135),
    )


def head_snoutx10k():
    # the "mrfixit" player of Cube 2 (snout-faced armoured soldier); Z up,
    # faces +X; the cfg scales by 800 %.  Neck plane tilted (front-low to
    # back-high) so the helmet and snout stay and the collar/backpack go.
    return iqm_head(
        "snoutx10k",
        "cube2-data",
        "usr/share/games/cube2/packages/models/snoutx10k/snoutx10k.iqm",
        {"Lower": "lower.jpg", "Upper": "upper.jpg"},
        keep=lambda V: (
            (V[:, 2] > 6.15 + 0.794 * np.maximum(0.325 - V[:, 0], 0))
            & (np.abs(V[:, 1]) < 0.8)
            & (V[:, 0] > -0.8)
        ),
    )


# ---------------------------------------------------------------- Lugaru
def read_solid(path):
    """Lugaru .solid: big-endian; nv, nt (int16); nv*xyz float32; per triangle
    6 int16 (vertex indices at 0,2,4), 3 float32 u, 3 float32 v (per corner)."""
    b = Path(path).read_bytes()
    nv, nt = struct.unpack_from(">hh", b, 0)
    V = np.frombuffer(b, ">f4", nv * 3, 4).reshape(nv, 3).astype(np.float64)
    rec = np.frombuffer(b, np.dtype([("i", ">i2", 6), ("u", ">f4", 3), ("v", ">f4", 3)]), nt, 4 + 12 * nv)
    tri = rec["i"][:, ::2].astype(np.int64)
    uv = np.stack([rec["u"], rec["v"]], -1).astype(np.float64)  # (nt, 3, 2)
    assert len(b) == 4 + 12 * nv + 36 * nt
    return V, tri, uv


def lugaru_head(name, model, texture, keep):
    root = package_root("lugaru-data")
    base = os.path.join(root, "usr/share/games/lugaru")
    V, tri, uv = read_solid(os.path.join(base, model))
    # per-corner UVs; Lugaru samples with v = 0 at the first (top) image row
    VT = uv.reshape(-1, 2).copy()
    VT[:, 1] = 1.0 - VT[:, 1]
    # corners with bit-identical UVs share one vt, so a vertex is split only
    # where the artist's UVs really differ (UV seams)
    VT, ft = np.unique(VT, axis=0, return_inverse=True)
    ft = ft.reshape(-1, 3)
    # Lugaru's triangles are clockwise (negative signed volume); make them
    # counter-clockwise so the OBJ's normals point outwards
    fv, ft = tri[:, [0, 2, 1]], ft[:, [0, 2, 1]]
    mat = os.path.splitext(os.path.basename(texture))[0]
    parts = crop([Part(mat, fv, ft)], V, keep(V))
    d = clean_dir(name)
    t, note = write_texture(os.path.join(base, texture), d)
    hdr = (
        f"{name}: head cut from lugaru-data {PACKAGES['lugaru-data']} /usr/share/games/lugaru/{model}\n"
        "converted from Lugaru .solid by tools/heads_debian.py; coordinates as in the .solid file"
    )
    st = write_obj(name, V, VT, None, parts, {mat: dict(map_Kd=t)}, hdr)
    st["notes"] = [note] if note else []
    return st


def head_lugaru_rabbit():
    return lugaru_head(
        "lugaru_rabbit",
        "Models/Body.solid",
        "Textures/FurBrownWhite.jpg",
        keep=lambda V: V[:, 1] < NECK["lugaru_rabbit"],
    )


def head_lugaru_wolf():
    return lugaru_head(
        "lugaru_wolf",
        "Models/Wolf.solid",
        "Textures/FurWolfGrey.jpg",
        keep=lambda V: V[:, 1] < NECK["lugaru_wolf"],
    )


# ------------------------------------------------------------------- MD2
def read_md2(data, frame=0):
    """Quake II MD2: frame `frame` decoded (byte * scale + translate), per-corner
    st indices; returns V, tri_xyz, tri_st, ST (s/skinwidth, t/skinheight)."""
    h = struct.unpack_from("<4s16i", data, 0)
    assert h[0] == b"IDP2" and h[1] == 8
    (skinw, skinh, framesize, _nskins, nxyz, nst, ntris, _ngl, _nframes, _oskins, ost, otris, oframes) = h[
        2:15
    ]
    st = np.frombuffer(data, "<i2", 2 * nst, ost).reshape(nst, 2).astype(np.float64)
    tr = np.frombuffer(data, "<i2", 6 * ntris, otris).reshape(ntris, 6).astype(np.int64)
    off = oframes + frame * framesize
    scale = np.array(struct.unpack_from("<3f", data, off), np.float64)
    trans = np.array(struct.unpack_from("<3f", data, off + 12), np.float64)
    vb = np.frombuffer(data, "u1", 4 * nxyz, off + 40).reshape(nxyz, 4)[:, :3].astype(np.float64)
    V = vb * scale + trans
    ST = np.c_[st[:, 0] / skinw, 1.0 - st[:, 1] / skinh]  # MD2 t: top origin
    return V, tr[:, :3], tr[:, 3:], ST


def ufoai_member(name):
    import zipfile

    root = package_root("ufoai-data")
    with zipfile.ZipFile(os.path.join(root, "usr/share/games/ufoai/base/0models.pk3")) as z:
        return z.read(name)


def md2_head(name, member, skin, flip=True):
    data = ufoai_member(member)
    V, fv, ft, ST = read_md2(data)
    if flip:  # MD2 triangles are clockwise; make them counter-clockwise
        fv, ft = fv[:, [0, 2, 1]], ft[:, [0, 2, 1]]
    mat = os.path.splitext(os.path.basename(skin))[0]
    parts = [Part(mat, fv, ft)]
    d = clean_dir(name)
    tmp = os.path.join(CACHE, "tmp_" + os.path.basename(skin))
    with open(tmp, "wb") as f:
        f.write(ufoai_member(skin))
    t, note = write_texture(tmp, d, os.path.basename(skin))
    os.remove(tmp)
    hdr = (
        f"{name}: from ufoai-data {PACKAGES['ufoai-data']} /usr/share/games/ufoai/base/0models.pk3:{member}\n"
        "converted from MD2 (frame 0) by tools/heads_debian.py; coordinates as decoded from the MD2"
    )
    st = write_obj(name, V, ST, None, parts, {mat: dict(map_Kd=t)}, hdr)
    st["notes"] = [note] if note else []
    return st


def head_ufoai_soldier_m01():
    # a separate head model (the game attaches it to the body at a tag): no crop
    return md2_head(
        "ufoai_soldier_m01", "models/soldiers/male/head01.md2", "models/soldiers/male/head01a.png"
    )


def head_ufoai_soldier_f09():
    return md2_head(
        "ufoai_soldier_f09", "models/soldiers/female/head09.md2", "models/soldiers/female/head09a.png"
    )


NECK = {
    "lugaru_rabbit": -190.0,
    "lugaru_wolf": -195.0,
    "frankie": 0.30,
}

HEADS = {
    "frankie": head_frankie,
    "snoutx10k": head_snoutx10k,
    "lugaru_rabbit": head_lugaru_rabbit,
    "lugaru_wolf": head_lugaru_wolf,
    "ufoai_soldier_m01": head_ufoai_soldier_m01,
    "ufoai_soldier_f09": head_ufoai_soldier_f09,
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("names", nargs="*")
    ap.add_argument("--list", action="store_true")
    a = ap.parse_args(argv)
    if a.list:
        print("\n".join(HEADS))
        return 0
    for n in a.names or list(HEADS):
        st = HEADS[n]()
        print(n, st)
    return 0


if __name__ == "__main__":
    sys.exit(main())
