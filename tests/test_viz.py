"""viz: exact footprint outlines, and scenes with robots, beams and trajectories written as PNG."""
import math

import numpy as np
import pytest

from lstp_jax import viz
from lstp_jax.config import Config, WorldConfig

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_footprint_outlines():
    c = viz.footprint_outline((1.0, -2.0), 0.3, (0.0, 0.0), 0.5)
    assert np.allclose(np.linalg.norm(c - [1.0, -2.0], axis=1), 0.5)
    sq = viz.footprint_outline((0.0, 0.0), math.pi / 4, (0.5, 0.5), 0.0)  # cube rotated 45°: a diamond
    assert sq.shape == (4, 2) and np.allclose(np.abs(sq).max(0), [math.sqrt(0.5)] * 2)
    st = viz.footprint_outline((0.0, 0.0), math.pi / 2, (1.0, 0.0), 0.5)  # capsule standing along y
    assert np.allclose(st.min(0), [-0.5, -1.5]) and np.allclose(st.max(0), [0.5, 1.5])
    # every stadium point is at distance 0.5 from the central segment
    d = np.abs(np.hypot(st[:, 0], np.maximum(np.abs(st[:, 1]) - 1.0, 0.0)) - 0.5)
    assert d.max() < 1e-9


def _scene(cfg):
    """A hand-made Scene (sphere, rotated cube, rotated capsule; two robots), built without jit."""
    import jax.numpy as jnp
    from lstp_jax.scenario import shape_table
    from lstp_jax.types import Obstacles, Scene
    half, rad = shape_table(cfg.world)
    shape = np.array([0, 1, 2])
    obs = Obstacles(shape=jnp.asarray(shape), pos=jnp.asarray([[0.0, 0.0], [1.5, 1.5], [-1.5, 1.5]]),
                    yaw=jnp.asarray([0.0, 0.4, 1.0]), half=jnp.asarray(half[shape]), radius=jnp.asarray(rad[shape]),
                    valid=jnp.ones(3, bool))
    return Scene(obstacles=obs, start_pos=jnp.asarray([[-2.0, -1.0], [2.0, -2.0]]), start_yaw=jnp.asarray([0.0, 3.0]),
                 goal=jnp.asarray([[2.0, -1.0], [-2.0, -2.0]]), pool=jnp.zeros((4, 2)), pool_valid=jnp.zeros(4, bool),
                 ok=jnp.asarray(True))


def test_draw_scene_png(tmp_path):
    cfg = Config(world=WorldConfig(arena=(6.0, 6.0), num_agents=2, num_obstacles=3))
    scene = _scene(cfg)
    traj = np.linspace(np.asarray(scene.start_pos), np.asarray(scene.goal), 20)
    out = tmp_path / "scene.png"
    ax = viz.draw_scene(scene, cfg, beams=True, trajectories=traj, outcomes=["success", "collision"],
                        out=out, title="test", beam_stride=4)
    assert out.read_bytes()[:8] == PNG_MAGIC
    import matplotlib.image
    img = matplotlib.image.imread(out)
    assert img.ndim == 3 and img.shape[0] > 100
    # 3 obstacles + arena frame + 2 robots + 1 red failure frame
    kinds = [type(p).__name__ for p in ax.patches]
    assert kinds.count("Polygon") == 3 and sum(1 for p in ax.patches if p.get_edgecolor()[:3] == (1, 0, 0)) == 1
    # explicit ranges work too
    ranges = np.full((2, cfg.lidar.beam_count), 2.0)
    viz.draw_scene(scene, cfg, beams=ranges, out=tmp_path / "b.png")
    assert (tmp_path / "b.png").read_bytes()[:8] == PNG_MAGIC


def test_plot_trajectories_needs_trajectories(tmp_path):
    with pytest.raises(ValueError, match="trajectories"):
        viz.plot_trajectories([{"policy": "x"}], tmp_path / "x.png")


@pytest.mark.parametrize("cols", [1, 2])
def test_a_long_figure_title_stays_inside_and_above_the_panels(cols):
    """The trajectory figure's title (one line per protocol, longer than two panels are wide) is
    wrapped inside the figure and drawn above every panel's own title, not over it."""
    plt = viz._plt()
    fig, axes = plt.subplots(2, cols, figsize=(3.4 * cols, 3.5 * 2), dpi=100, squeeze=False)
    for ax in axes.ravel():
        ax.set_title("LSTP-Net (lstp)\nepisode 0: 10/10 arrived", fontsize=8)
    title = ("Table II, original code's world: 10 agents swapping across a circle (r = 17 m), "
             "35 obstacles in 20x20 m")
    viz.title_above_panels(fig, title)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    sup = fig._suptitle.get_window_extent(r)
    fw, fh = fig.bbox.width, fig.bbox.height
    assert sup.x0 >= 0 and sup.x1 <= fw and sup.y1 <= fh, (sup, fw, fh)
    for ax in axes[0]:
        assert ax.title.get_window_extent(r).y1 <= sup.y0 + 1, "the figure title covers a panel title"
    assert fig._suptitle.get_text().replace("\n", " ") == title
    plt.close(fig)
