"""The plotting helper's axes: a clamped log axis says so at its floor."""

import numpy as np

from turbid3d_cli.core import figures


def test_floor_label_replaces_only_the_lowest_log_tick():
    ax = figures.Axes((1e-5, 1.0), (0.0, 1.0), logx=True, floor_label="<=1e-5")
    assert ax._tick_text(1e-5, ax.x0, True) == "<=1e-5"
    assert ax._tick_text(1e-4, ax.x0, True) != "<=1e-5"
    plain = figures.Axes((1e-5, 1.0), (0.0, 1.0), logx=True)
    assert plain._tick_text(1e-5, plain.x0, True) == figures._fmt(1e-5)
    # a linear axis never takes it, even at its lower end
    assert ax._tick_text(0.0, ax.y0, False) == figures._fmt(0.0)


def test_floor_label_is_drawn():
    """The labelled axis differs from the plain one only left of the plot, at the floor."""
    a = figures.Axes((0, 1), (1e-5, 1.0), logy=True, floor_label="<=1e-5").render()
    b = figures.Axes((0, 1), (1e-5, 1.0), logy=True).render()
    diff = np.argwhere((a != b).any(axis=-1))
    assert diff.size
    _, v = figures.Axes((0, 1), (1e-5, 1.0), logy=True).px(0.0, 1e-5)
    assert diff[:, 1].max() < 70  # inside the left margin (the tick labels)
    assert abs(np.median(diff[:, 0]) - float(v)) < 8  # on the floor's grid line


def test_a_png_cut_short_is_told_from_a_whole_one(tmp_path):
    """`png_is_whole`: a PNG as written ends with its IEND chunk; a byte less, a PNG's
    first half, or another file is not whole."""
    from turbid3d_cli.io.images import png_is_whole, write_png

    path = tmp_path / "a.png"
    write_png(path, np.arange(64 * 48, dtype=np.uint16).reshape(48, 64))
    assert png_is_whole(path)
    whole = path.read_bytes()
    for broken in (whole[:-1], whole[:len(whole) // 2], b"\x89PNG", b"GIF89a" + whole[6:]):
        path.write_bytes(broken)
        assert not png_is_whole(path)
    assert not png_is_whole(tmp_path / "none.png")
