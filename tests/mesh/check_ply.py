#!/usr/bin/env python3
"""Checks a world mesh from `ufo-bench world --mesh` as trimesh reads it: the declared vertex and
face counts, the per-face class, instance and colour, the classes in range and coloured as the
project colours them, the terrain present, and the mesh inside the scenario's world.

    python3 tests/mesh/check_ply.py target/ci-world/world.ply target/ci-world/world.json
"""

import json
import sys

import numpy as np
import trimesh

# Class colours (`Class::color_rgb8`), by class index.
COLOURS = {
    0: (0, 0, 0), 1: (0, 0, 255), 2: (255, 0, 0), 3: (255, 200, 0), 4: (0, 255, 0),
    5: (160, 70, 20), 6: (0, 200, 255), 7: (100, 100, 100), 8: (200, 240, 200), 9: (0, 86, 0),
}


def main(ply, world_json):
    with open(ply, "rb") as f:
        header = f.read(4096).split(b"end_header\n")[0].decode("ascii")
    declared = {line.split()[1]: int(line.split()[2]) for line in header.splitlines() if line.startswith("element ")}
    mesh = trimesh.load(ply, process=False)
    assert len(mesh.vertices) == declared["vertex"], (len(mesh.vertices), declared)
    assert len(mesh.faces) == declared["face"], (len(mesh.faces), declared)
    face = mesh.metadata["_ply_raw"]["face"]["data"]
    for name in ("class", "instance", "red", "green", "blue"):
        assert name in face.dtype.names, f"face property {name} missing: {face.dtype.names}"
    classes = face["class"].ravel()
    assert classes.max() < 10, f"class {classes.max()} out of range"
    assert (face["instance"].ravel() == 0).any(), "no terrain faces"
    rgb = np.stack([face[c].ravel() for c in ("red", "green", "blue")], axis=1)
    for k, colour in COLOURS.items():
        sel = classes == k
        if sel.any():
            assert (rgb[sel] == colour).all(), f"class {k} not coloured {colour}"
    world = json.load(open(world_json))
    half = np.array(world["size_m"]) / 2 + 1e-3
    terrain = np.unique(mesh.faces[face["instance"].ravel() == 0])
    xy = mesh.vertices[terrain, :2]
    assert (np.abs(xy) <= half).all(), f"terrain outside the world's {world['size_m']} m"
    print(f"{ply}: {len(mesh.vertices):,} vertices, {len(mesh.faces):,} faces, classes "
          f"{sorted(set(classes.tolist()))}, as trimesh {trimesh.__version__} reads it: ok")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
