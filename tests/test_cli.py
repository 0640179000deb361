import re

import numpy as np
import pytest

from ncpkit.cli import build_parser, main
from ncpkit.datasets import make_creatures
from ncpkit.io import load_map, load_model


@pytest.fixture(scope="module")
def mesh_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("meshes")
    for s in make_creatures(3, 300, random_state=1):
        s.save(d / f"{s.name}.off")
    return d


def test_info_reports_facts_and_problems(mesh_dir, tmp_path, capsys):
    assert main(["info", str(mesh_dir / "creature_000.off")]) == 0
    out = capsys.readouterr().out
    assert "vertices    300" in out and "components  1" in out and "problems    none" in out
    bad = tmp_path / "bad.off"
    bad.write_text("OFF\n4 1 0\n0 0 0\n1 0 0\n0 1 0\n5 5 5\n3 0 1 2\n")
    assert main(["info", str(bad)]) == 1
    assert "unreferenced" in capsys.readouterr().out


def test_fit_then_match_and_never_overwrite(mesh_dir, tmp_path, capsys):
    model = tmp_path / "model.ncp"
    args = ["fit", str(mesh_dir), "--out", str(model), "--n-iter-stage1", "2",
            "--n-iter-stage2", "2", "--k", "40", "--train-vertices", "200"]
    assert main(args) == 0 and model.is_file()
    capsys.readouterr()
    assert main(args) == 2
    assert "--force" in capsys.readouterr().err
    out = tmp_path / "map.txt"
    a, b = mesh_dir / "creature_000.off", mesh_dir / "creature_001.off"
    assert main(["match", str(model), str(a), str(b), "--out", str(out)]) == 0
    p2p = load_map(out)
    assert p2p.shape == (300,) and p2p.min() >= 0 and p2p.max() < 300
    assert "0-based" in out.read_text().splitlines()[3]
    before = out.read_text()
    capsys.readouterr()
    assert main(["match", str(model), str(a), str(b), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert out.read_text() == before
    assert main(["match", str(model), str(a), str(b), "--out", str(out), "--force",
                 "--one-based"]) == 0
    np.testing.assert_array_equal(load_map(out), p2p)


def test_demo_runs_small(capsys):
    assert main(["demo", "--n-train", "3", "--n-test", "2", "--n-vertices", "300",
                 "--n-iter", "2", "--k", "40", "--width", "16"]) == 0
    out = capsys.readouterr().out
    assert "stage 1" in out and "stage 2" in out and "geodesic error" in out
    assert "round 2" not in out and "read together" not in out
    # the comparison says which way it goes, not a signed percentage
    assert re.search(r"stage 2 vs stage 1: \d+% (lower|higher) error", out)


def test_input_option_reaches_both_stages(mesh_dir, tmp_path, capsys):
    assert main(["demo", "--n-train", "3", "--n-test", "2", "--n-vertices", "300",
                 "--n-iter", "2", "--k", "40", "--width", "16", "--input", "xyz+wks"]) == 0
    model = tmp_path / "m.ncp"
    assert main(["fit", str(mesh_dir), "--n-iter", "2", "--k", "40", "--train-vertices", "200",
                 "--input", "xyz+wks", "--out", str(model)]) == 0
    assert load_model(model).input_features == "xyz+wks"
    with pytest.raises(SystemExit):
        main(["demo", "--input", "normals"])
    assert "--input" in capsys.readouterr().err


def test_stage2_rounds(mesh_dir, tmp_path, capsys):
    assert main(["demo", "--n-train", "3", "--n-test", "2", "--n-vertices", "300",
                 "--n-iter", "2", "--k", "40", "--width", "16", "--stage2-rounds", "2"]) == 0
    out = capsys.readouterr().out
    assert "stage 2, round 2" in out and "rounds read together" in out
    fit = ["fit", str(mesh_dir), "--n-iter", "2", "--k", "40", "--train-vertices", "200"]
    one, two = tmp_path / "one.ncp", tmp_path / "two.ncp"
    assert main(fit + ["--out", str(one)]) == 0
    assert main(fit + ["--out", str(two), "--stage2-rounds", "2"]) == 0
    # the saved model is the second round (same seed: round 1 is the one-round model)
    shape = make_creatures(1, 300, random_state=5)
    assert not np.allclose(load_model(one).predict(shape)[0], load_model(two).predict(shape)[0])
    with pytest.raises(SystemExit):
        main(["demo", "--stage2-rounds", "0"])
    assert "stage2-rounds" in capsys.readouterr().err


@pytest.mark.filterwarnings("ignore::ncpkit.estimators.CycleConsistencyWarning")
def test_fit_refines_the_supervision_and_the_saved_maps(mesh_dir, tmp_path, capsys):
    fit = ["fit", str(mesh_dir), "--n-iter", "2", "--k", "40", "--train-vertices", "200"]
    plain, refined = tmp_path / "plain.ncp", tmp_path / "refined.ncp"
    assert main(fit + ["--out", str(plain)]) == 0
    assert main(fit + ["--out", str(refined), "--refine-supervision", "30:2:b",
                       "--refine", "30:2"]) == 0
    model = load_model(refined)
    assert (model.zoomout, model.zoomout_final_iter, model.zoomout_bijective) == (30, 1, False)
    # the network learned from other (refined) maps, so it reads shapes otherwise
    shape = make_creatures(1, 300, random_state=5)
    assert not np.allclose(load_model(plain).predict(shape)[0], model.predict(shape)[0])
    # a schedule: two projections on 20 functions, then one on 30, both directions
    ladder = tmp_path / "ladder.ncp"
    assert main(fit + ["--out", str(ladder), "--refine", "20:2:b,30:1:b"]) == 0
    model = load_model(ladder)
    assert (model.zoomout, model.zoomout_bijective) == ([20, 20, 30], True)
    assert model.match(make_creatures(2, 300, random_state=5), pairs=[(0, 1)])[(0, 1)].shape \
        == (300,)
    for bad in ("30", "30:0", "30:2:x", "20:2,30"):
        with pytest.raises(SystemExit):
            main(fit + ["--out", str(tmp_path / "x.ncp"), "--refine", bad])
        assert "K:N" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(fit + ["--out", str(tmp_path / "x.ncp"), "--refine", "20:2:b,30:1"])
    assert "all end in ':b'" in capsys.readouterr().err


def test_every_option_says_what_it_does():
    parser = build_parser()
    commands = next(a for a in parser._actions if a.dest == "command").choices
    for name, sub in commands.items():
        for action in sub._actions:
            if action.dest != "help":
                assert action.help, f"ncpkit {name}: {action.option_strings or action.dest}"
