import numpy as np
import pytest

pytest.importorskip("matplotlib")
import matplotlib

matplotlib.use("Agg")

from ncpkit import viz  # noqa: E402
from ncpkit.datasets import as_point_clouds, make_creatures  # noqa: E402


@pytest.fixture(scope="module")
def pair():
    return make_creatures(2, 300, random_state=0)


def test_plot_shape_mesh_and_cloud(pair, tmp_path):
    import matplotlib.pyplot as plt

    s = pair[0]
    fig = viz.plot_shape(s, s.vertices[:, 2], colorbar=True)
    assert isinstance(fig, matplotlib.figure.Figure)
    coll = fig.axes[0].collections[0]
    assert len(coll.get_facecolors()) == s.n_faces
    fig2 = viz.plot_shape(as_point_clouds(s)[0])
    assert len(fig2.axes[0].collections[0].get_offsets()) == s.n_vertices
    with pytest.raises(ValueError, match=s.name):
        viz.plot_shape(s, np.zeros(3))
    plt.close("all")


def test_plot_map_transfers_colours(pair):
    import matplotlib.pyplot as plt

    s, t = pair
    p2p = np.zeros(s.n_vertices, int)  # everything to vertex 0: one uniform colour on s
    fig = viz.plot_map(s, t, p2p)
    assert len(fig.axes) == 2
    cols = fig.axes[0].collections[0].get_facecolors()
    # shading changes brightness only: all faces share the chroma of t's vertex 0
    c0 = viz.xyz_colors(t)[0]
    ratio = cols[:, :3] / c0
    assert np.allclose(ratio, ratio[:, :1], atol=1e-6)
    with pytest.raises(ValueError, match=s.name):
        viz.plot_map(s, t, p2p[:5])
    plt.close("all")


def test_plot_princeton_and_save(tmp_path):
    import matplotlib.pyplot as plt
    from ncpkit.metrics import princeton_curve

    e = np.random.RandomState(0).rand(100) * 0.2
    fig = viz.plot_princeton({"a": e, "b": princeton_curve(e / 2)})
    lines = fig.axes[0].get_lines()
    assert len(lines) == 2 and np.all(np.diff(lines[0].get_ydata()) >= 0)
    p = tmp_path / "curve.png"
    viz.save_figure(fig, p)
    assert p.stat().st_size > 0
    with pytest.raises(FileExistsError):
        viz.save_figure(fig, p)
    viz.save_figure(fig, p, overwrite=True)
    with pytest.raises(ValueError):
        viz.plot_princeton({})
    plt.close("all")
