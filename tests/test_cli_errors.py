"""``ncpkit`` reports problems with its input in one line on stderr, exit status 2."""

import json
import os

import numpy as np
import pytest
import torch
import trimesh

from ncpkit.cli import main
from ncpkit.datasets import make_creatures
from ncpkit.io import ModelFileError, load_map, load_model


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """Three meshes and a model fitted by ``ncpkit fit`` (options every version has)."""
    d = tmp_path_factory.mktemp("cli")
    meshes = d / "meshes"
    meshes.mkdir()
    for s in make_creatures(3, 300, random_state=1):
        s.save(meshes / f"{s.name}.off")
    model = d / "model.ncp"
    assert main(["fit", str(meshes), "--out", str(model), "--n-iter-stage1", "2",
                 "--n-iter-stage2", "2", "--k", "40", "--train-vertices", "200"]) == 0
    return d, meshes, model


def _one_error_line(capsys, *words):
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("ncpkit: error: ") and "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def _edit_model(src, dst, *, params=None, state=None, attributes=None):
    payload = torch.load(src, weights_only=True)
    if attributes is not None:
        payload["extra_json"] = json.dumps(attributes)
    if params is not None:
        p = json.loads(payload["params_json"])
        p.update(params)
        payload["params_json"] = json.dumps(p)
    if state is not None:
        payload["state_dict"] = state(payload["state_dict"])
    torch.save(payload, dst)
    return dst


def test_fit_quick_options_and_a_quiet_saved_model(work, tmp_path):
    _, meshes, _ = work
    model = tmp_path / "quick.ncp"
    assert main(["fit", str(meshes), "--out", str(model), "--n-iter", "2",
                 "--n-iter-stage2", "3", "--k", "40", "--width", "16", "--threads", "1",
                 "--train-vertices", "200"]) == 0
    est = load_model(model)
    assert est.verbose is False  # fitted with verbose=True, saved quiet
    assert est.width == 16 and est.k == 40 and est.n_threads == 1
    assert est.n_iter == 3 and est.n_iter_ == 3  # --n-iter-stage2 overrides --n-iter


def test_saved_model_is_quiet(work):
    assert load_model(work[2]).verbose is False


def test_missing_files(work, tmp_path, capsys):
    d, meshes, model = work
    a, b = meshes / "creature_000.off", meshes / "creature_001.off"
    out = str(tmp_path / "m.txt")
    capsys.readouterr()
    assert main(["match", str(tmp_path / "nope.ncp"), str(a), str(b), "--out", out]) == 2
    _one_error_line(capsys, "nope.ncp", "no such model file")
    assert main(["match", str(model), str(tmp_path / "gone.off"), str(b), "--out", out]) == 2
    _one_error_line(capsys, "gone.off", "no such file")
    assert main(["fit", str(tmp_path / "nodir"), "--out", str(tmp_path / "x.ncp")]) == 2
    _one_error_line(capsys, "nodir", "no such file or folder")
    assert main(["fit", str(tmp_path), "--out", str(tmp_path / "x.ncp")]) == 2
    _one_error_line(capsys, str(tmp_path), "no shape files")
    assert not os.path.exists(out) and not (tmp_path / "x.ncp").exists()


def test_random_bytes_and_bad_meshes(work, tmp_path, capsys):
    _, meshes, model = work
    b = str(meshes / "creature_001.off")
    noise = tmp_path / "noise.off"
    noise.write_bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    out = str(tmp_path / "m.txt")
    assert main(["match", str(model), str(noise), b, "--out", out]) == 2
    line = _one_error_line(capsys, "noise.off", "not a readable mesh or point cloud (")
    assert "charset" not in line and "Module" not in line
    short = tmp_path / "short.off"
    short.write_text("OFF\n3 1 0\n0 0\n")
    assert main(["match", str(model), str(short), b, "--out", out]) == 2
    _one_error_line(capsys, "short.off", "not a readable mesh or point cloud (")
    bad = tmp_path / "bad.off"
    bad.write_text("OFF\n4 1 0\n0 0 0\n1 0 0\n0 1 0\n5 5 5\n3 0 1 2\n")
    assert main(["match", str(model), str(bad), b, "--out", out]) == 2
    line = _one_error_line(capsys, "bad.off", "unreferenced vertices")
    assert "bad.off: shape 'bad'" in line  # the file is named once
    bad_dir = tmp_path / "fitdir"
    bad_dir.mkdir()
    (bad_dir / "a.off").write_bytes(noise.read_bytes())
    (bad_dir / "b.off").write_text((meshes / "creature_000.off").read_text())
    assert main(["fit", str(bad_dir), "--out", str(tmp_path / "x.ncp")]) == 2
    _one_error_line(capsys, "a.off", "not a readable mesh or point cloud")
    assert not os.path.exists(out)


def test_match_point_clouds(work, tmp_path, capsys):
    _, meshes, model = work
    shapes = make_creatures(3, 300, random_state=1)
    ply = tmp_path / "cloud.ply"
    trimesh.PointCloud(shapes[0].vertices).export(str(ply))  # vertices, no faces
    txt = tmp_path / "cloud.txt"
    np.savetxt(txt, shapes[1].vertices * 3.0 + 1.0)  # any scale and place: normalised
    out = tmp_path / "pc.txt"
    assert main(["match", str(model), str(ply), str(txt), "--out", str(out)]) == 0
    p2p = load_map(out)
    assert p2p.shape == (300,) and p2p.min() >= 0 and p2p.max() < 300
    out2 = tmp_path / "pc_mesh.txt"
    assert main(["match", str(model), str(txt), str(meshes / "creature_002.off"),
                 "--out", str(out2)]) == 0
    assert load_map(out2).shape == (300,)
    junk = tmp_path / "junk.txt"
    junk.write_text("1 2\n3 4\n")
    assert main(["match", str(model), str(junk), str(txt), "--out", str(tmp_path / "j")]) == 2
    _one_error_line(capsys, "junk.txt", "x y z")


def test_model_files_with_unknown_parameters_or_wrong_weights(work, tmp_path, capsys):
    _, meshes, model = work
    a, b = str(meshes / "creature_000.off"), str(meshes / "creature_001.off")
    unknown = _edit_model(model, tmp_path / "unknown.ncp", params={"bogus_option": 3})
    with pytest.raises(ModelFileError, match=r"unknown\.ncp.*no parameter 'bogus_option'"):
        load_model(unknown)
    wider = _edit_model(model, tmp_path / "wider.ncp", params={"width": 32})
    with pytest.raises(ModelFileError, match=r"wider\.ncp.*weights.*do not fit"):
        load_model(wider)

    def drop_one(state):
        state = dict(state)
        state.pop(sorted(state)[0])
        return state

    missing = _edit_model(model, tmp_path / "missing.ncp", state=drop_one)
    with pytest.raises(ModelFileError, match=r"missing\.ncp.*do not fit"):
        load_model(missing)
    odd = _edit_model(model, tmp_path / "odd.ncp", attributes={"predict": 1})
    with pytest.raises(ModelFileError, match=r"odd\.ncp.*'predict' are not fitted attributes"):
        load_model(odd)
    out = str(tmp_path / "m.txt")
    capsys.readouterr()
    for bad in (unknown, wider, missing, odd):
        assert main(["match", str(bad), a, b, "--out", out]) == 2
        _one_error_line(capsys, bad.name)
    junk = tmp_path / "junk.ncp"
    junk.write_bytes(b"not a model")
    assert main(["match", str(junk), a, b, "--out", out]) == 2
    _one_error_line(capsys, "junk.ncp", "not a readable ncpkit model")
    assert not os.path.exists(out)
