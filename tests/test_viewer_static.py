"""Static pages (rendered in headless Chromium), PNG figures and the `pft view --static` / `pft plot` commands."""

import base64
import re

import numpy as np
import pytest
import umsgpack

from pft import FlowTube, State, TaskLibrary
from pft.datasets import world2d
from pft_cli.main import main as pft_main
from viewer import scene as s
from viewer.screenshot import colour_fraction, find_chromium, read_png, screenshot
from viewer.static import StaticTransport, tubes_html, write_tubes_html


def tube(points, sigma=0.25):
    points = np.asarray(points, float)
    n, d = points.shape
    cov = np.tile(np.eye(d) * sigma ** 2, (n, 1, 1))
    t = np.linspace(0.0, 3.0, n)
    return FlowTube.from_moments(points, cov, t, np.full(n, 0.1), n_dims=d, has_orientation=False,
                                 regularized=True)


def three_tubes(d=2):
    u = np.linspace(0.0, 1.0, 40)[:, None]
    lines = {"left": [[1, 1], [-2, 1]], "to_bin": [[1, 1], [5, 4]], "to_x": [[1, 1], [1, 5]]}
    out = {}
    for label, (a, b) in lines.items():
        pts = (1 - u) * np.array(a, float) + u * np.array(b, float)
        if d == 3:
            pts = np.hstack([pts, 0.5 * u])
        out[label] = tube(pts)
    return out


def env(d=2):
    P = np.array([[1, 1], [1, 1], [5, 4], [1, 5]], float)
    if d == 3:
        P = np.hstack([P, np.zeros((4, 1))])
    return State.from_arrays(0.0, P, names=["effector", "box", "bin", "x"])


def decoded_commands(html):
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    lib = TaskLibrary()
    for m in ("to_bin", "left", "to_x"):
        lib.learn_activity(m, world2d.generate(m, 5, rng=1), n_envs=10, rng=0)
    path = tmp_path_factory.mktemp("lib") / "lib2d.npz"
    lib.save(path)
    return path


def test_static_transport_keeps_the_last_object_and_transform_per_path():
    t = StaticTransport()
    view_cmds = s.tube_commands("a", three_tubes()["left"], 0xFF0000, s.Frame.around(np.zeros((2, 2)) + [[0, 0], [1, 1]], "2d"))
    for c in view_cmds:
        t.send(c)
    for c in view_cmds:              # sending the same scene twice must not duplicate it
        t.send(c)
    docs = decoded_commands(t.html())
    objects = [d["path"] for d in docs if d["type"] == "set_object"]
    assert len(objects) == len(set(objects))
    assert "/meshcat/pft/scene/tubes/a/mean" in objects
    t.send(s.Delete(s.node_path("scene", "tubes", "a")))
    assert not [d for d in decoded_commands(t.html()) if "/tubes/a" in d["path"]]


def test_tubes_html_is_self_contained_and_lists_every_tube():
    html = tubes_html(three_tubes(), env())
    assert "MeshCat.Viewer" in html and "<script src" not in html   # bundled JavaScript, no network
    paths = {d["path"] for d in decoded_commands(html)}
    for label in ("left", "to_bin", "to_x"):
        assert f"/meshcat/pft/scene/tubes/{label}/mean" in paths
        assert f"/meshcat/pft/bars/{label}/bar" in paths
    assert "/meshcat/pft/scene/objects/bin/body" in paths


def test_tubes_html_needs_a_tube():
    with pytest.raises(ValueError, match="tubes: expected at least one tube"):
        tubes_html({}, None)


@pytest.mark.parametrize("d", [2, 3])
def test_static_page_renders_the_tubes_in_their_colours(tmp_path, d):
    chromium = find_chromium()
    if chromium is None:
        pytest.skip("Chromium is not installed (apt-get install chromium); cannot render the page")
    page = write_tubes_html(tmp_path / "tubes.html", three_tubes(d), env(d))
    rgb = read_png(screenshot(page, tmp_path / "shot.png", size=(900, 600), chromium=chromium))
    assert rgb.shape == (600, 900, 3)
    assert rgb.std() > 5.0, "the screenshot is blank"
    # The left 55 % holds the scene; the legend bars (also in the task colours) are to the right.
    scene_part = rgb[:, : int(0.55 * rgb.shape[1])]
    colors = s.task_colors(three_tubes())
    for label in ("left", "to_bin", "to_x"):
        fraction = colour_fraction(scene_part, colors[label])
        assert fraction > 0.002, f"{label}'s colour covers only {fraction:.4%} of the scene"
    # A colour no tube has is absent, so the check above is not vacuous.
    assert colour_fraction(scene_part, 0xFF00FF) < 0.0005


def test_colour_fraction_counts_blended_pixels():
    rgb = np.full((10, 10, 3), 250, np.uint8)
    blue = np.array([0x1F, 0x77, 0xB4], float)
    rgb[:5] = (0.3 * blue + 0.7 * 250).astype(np.uint8)      # 30 % opaque blue
    assert colour_fraction(rgb, 0x1F77B4) == pytest.approx(0.5)
    assert colour_fraction(rgb, 0xD62728) == 0.0


def test_plot_figures_are_written_with_task_colours(tmp_path):
    pytest.importorskip("matplotlib", reason="the plot extra is not installed: pip install 'pft[plot]'")
    from viewer.plot import plot_loglik, plot_tubes

    tubes = three_tubes()
    png = plot_tubes([(tubes, env()), (tubes, None)], tmp_path / "tubes.png", titles=["a", "b"])
    rgb = read_png(png)
    colors = s.task_colors(tubes)
    assert all(colour_fraction(rgb, colors[label], background=0xFFFFFF) > 0.001 for label in tubes)
    t = np.linspace(0, 2, 21)
    png = plot_loglik([(t, {"left": -t * 10, "to_bin": -t, "unknown": np.full(21, -1000.0)})], tmp_path / "ll.png")
    rgb = read_png(png)
    assert colour_fraction(rgb, colors["to_bin"], background=0xFFFFFF) > 0.0005
    with pytest.raises(ValueError, match=r"loglik\['a'\]: expected shape"):
        plot_loglik([(t, {"a": t[:3]})], tmp_path / "bad.png")


def test_pft_view_static_and_pft_plot_commands(tmp_path, library, capsys):
    page = tmp_path / "lib.html"
    assert pft_main(["view", "--static", str(page), "--library", str(library), "--environment", "world2d:3"]) == 0
    paths = {d["path"] for d in decoded_commands(page.read_text())}
    assert {f"/meshcat/pft/scene/tubes/{m}/mean" for m in ("to_bin", "left", "to_x")} <= paths
    assert "/meshcat/pft/scene/objects/ball/body" in paths
    pytest.importorskip("matplotlib", reason="the plot extra is not installed: pip install 'pft[plot]'")
    out = tmp_path / "f72.png"
    assert pft_main(["plot", "tubes", "--library", str(library), "--environment", "world2d:static",
                     "--environment", "world2d:5", "-o", str(out)]) == 0
    assert read_png(out).shape[1] > read_png(out).shape[0]           # two panels side by side
    out = tmp_path / "f74.png"
    assert pft_main(["plot", "loglik", "--library", str(library), "--run", "world2d:to_x:3", "-o", str(out)]) == 0
    assert out.stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out


def test_pft_view_needs_a_robot_or_static(capsys, library):
    assert pft_main(["view"]) == 2
    assert pft_main(["view", "--static", "x.html"]) == 2
    assert "--library" in capsys.readouterr().err
    # the CLI reports a bad argument in one line (pft_cli.main), without a traceback
    assert pft_main(["view", "--static", "x.html", "--library", str(library), "--environment", "world2d:nope"]) == 1
    assert "--environment: expected world2d:static or world2d:SEED" in capsys.readouterr().err
