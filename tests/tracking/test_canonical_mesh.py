"""The subject's canonical mesh (track-canonical): the fitted shape on the template, as OBJ and PLY."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import trimesh

from tracking.fitting.canonical import canonical_mesh, canonical_vertices, encode_mesh
from tracking.fitting.fit import SubjectFit
from tracking.fitting.model import prepare_model
from tracking.flame import save_flame_dir


def test_the_canonical_mesh_is_the_shape_on_the_template_and_reads_back(head, tmp_path: Path) -> None:
    save_flame_dir(head.assets, tmp_path / "flame")
    model = prepare_model(tmp_path / "flame", teeth=False)
    n = model.assets.n_shape
    shape = np.zeros(n, np.float32)
    shape[:3] = [2.0, -1.0, 0.5]
    fit = SubjectFit(shape=shape, albedo=np.zeros((model.assets.n_vertices, 3), np.float32),
                     sh=np.zeros((9, 3), np.float32), flame_version=model.version)
    vertices = canonical_vertices(model, fit)
    moved = np.linalg.norm(vertices - model.assets.v_template, axis=1)
    assert moved.max() > 1e-4  # the shape moved the template
    expected = model.assets.v_template + model.assets.shapedirs[:, :, 0] * 2.0 - model.assets.shapedirs[:, :, 1] \
        + model.assets.shapedirs[:, :, 2] * 0.5
    assert np.allclose(vertices, expected, atol=1e-6)
    mesh = canonical_mesh(model, fit)
    for ext in ("obj", "ply"):
        back = trimesh.load(io.BytesIO(encode_mesh(mesh, ext)), file_type=ext, process=False)
        assert back.vertices.shape == vertices.shape and np.allclose(back.vertices, vertices, atol=1e-6)
        assert np.array_equal(back.faces, model.assets.f)
