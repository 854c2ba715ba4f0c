"""The obstacle world: params errors, rendering per property, LiDAR truth, labels, Parquet round trip."""
import dataclasses
import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from stages import artifacts  # noqa: E402
from stages.params import (ENVIRONMENT_PROPERTIES, LabelParams, LidarParams, ObstacleWorldParams,  # noqa: E402
                           ParamsError, build)
from stages.simulate import frames as frames_mod  # noqa: E402
from stages.simulate import lidar  # noqa: E402
from stages.simulate.camera import SceneRenderer, apply_effects, decode_png  # noqa: E402
from stages.simulate.labels import expert_labels, luminance  # noqa: E402
from stages.simulate.world import (Layout, Path, footprint_distance, make_layout, make_obstacle,  # noqa: E402
                                   make_paths, world_rng)

KEY = "simulate.obstacles"
SMALL = ObstacleWorldParams(image_size=64, steps_per_path=3, sheet_samples=1,
                            lidar=LidarParams(n_rays=61))


def layout_of(*obstacles) -> Layout:
    return Layout("train", tuple(obstacles), 40.0)


def wall_ahead(distance: float, kind: str = "wall", y: float = 0.0) -> Layout:
    """A wall (or other kind) whose near face is ``distance`` m ahead of a robot at the origin facing +x."""
    ob = make_obstacle(kind, 0.0, 0.0, 0.0, np.random.default_rng(0))
    if kind == "wall":  # turn it across the path: its near face is hy from its centre
        ob = dataclasses.replace(ob, yaw=math.pi / 2, hx=ob.hy, hy=ob.hx)
    return layout_of(dataclasses.replace(ob, x=distance + ob.hx, y=y))


# ----------------------------------------------------------------------------------------------
# params
# ----------------------------------------------------------------------------------------------
def test_unknown_property_name_is_rejected_by_key():
    with pytest.raises(ParamsError, match=r"simulate\.obstacles\.property_mix\.fog"):
        build(ObstacleWorldParams, {"property_mix": {"fog": 1.0}}, prefix=KEY)


def test_unknown_obstacle_kind_and_fault_mode_are_rejected_by_key():
    with pytest.raises(ParamsError, match=r"simulate\.obstacles\.test\.kinds.*'unicorn'"):
        build(ObstacleWorldParams, {"test": {"kinds": ["pole", "unicorn"]}}, prefix=KEY)
    with pytest.raises(ParamsError, match=r"fault_modes.*'wet'"):
        build(ObstacleWorldParams, {"fault_modes": ["wet"]}, prefix=KEY)


def test_impossible_world_params_fail_naming_the_key():
    with pytest.raises(ParamsError, match="start_distance_min"):
        build(ObstacleWorldParams, {"start_distance_min": 9.0, "start_distance_max": 5.0}, prefix=KEY)
    with pytest.raises(ParamsError, match="blocked_distance"):
        build(ObstacleWorldParams, {"lidar": {"blocked_distance": 40.0}}, prefix=KEY)
    crowded = dataclasses.replace(SMALL.train, n_obstacles=400, arena_size=20.0)
    with pytest.raises(ParamsError, match=r"simulate\.obstacles\.train\.n_obstacles"):
        make_layout("train", crowded, np.random.default_rng(0))


# ----------------------------------------------------------------------------------------------
# layouts and paths
# ----------------------------------------------------------------------------------------------
def test_paths_are_seeded_keep_clear_and_follow_the_mix():
    params = dataclasses.replace(SMALL, train=dataclasses.replace(SMALL.train, n_paths=20, n_obstacles=25,
                                                                  arena_size=50.0))
    layout, paths = frames_mod.build_world("train", params)
    layout2, paths2 = frames_mod.build_world("train", params)
    assert layout == layout2
    assert all(np.array_equal(a.x, b.x) and a.property == b.property for a, b in zip(paths, paths2))
    fp = layout.footprints()
    for p in paths:
        pts = np.stack([p.x, p.y], axis=1)
        assert footprint_distance(pts, fp).min() >= params.clearance - 1e-9
    assert [p.property for p in paths] == [q for q in ENVIRONMENT_PROPERTIES for _ in range(2)]
    assert sum(p.fault_mode != "none" for p in paths) == 1  # 5 % of 20


def test_test_world_has_kinds_absent_from_train():
    params = ObstacleWorldParams()
    assert len(set(params.test.kinds) - set(params.train.kinds)) >= 2


# ----------------------------------------------------------------------------------------------
# rendering
# ----------------------------------------------------------------------------------------------
def render_property(layout: Layout, prop: str, fault: str = "none") -> np.ndarray:
    with SceneRenderer(layout, prop, SMALL) as scene:
        scene.place(0.0, 0.0, 0.0)
        image = scene.render()
    return apply_effects(image, prop, fault, np.random.default_rng(0), SMALL.effects)


def test_every_property_renders_a_non_blank_frame_with_the_expected_statistics():
    layout = layout_of(make_obstacle("building", 9.0, 0.0, 0.0, np.random.default_rng(1)))
    img = {p: render_property(layout, p) for p in ENVIRONMENT_PROPERTIES}
    for prop, im in img.items():
        assert im.shape == (64, 64, 3) and im.dtype == np.uint8, prop
        assert im.std() > 3.0, f"{prop} frame is blank"
    lum = {p: luminance(im) for p, im in img.items()}
    mean = {p: im.reshape(-1, 3).astype(float).mean(0) for p, im in img.items()}
    lower = {p: im[40:].reshape(-1, 3).astype(float).mean(0) for p, im in img.items()}  # the ground
    top = {p: luminance(im[:16]) for p, im in img.items()}  # the sky
    assert lum["night"] < lum["day"] and lum["dusk"] < lum["day"]
    assert lum["night"] < 0.15 and top["night"] < top["dusk"] < top["day"]
    assert lum["snow"] > lum["day"]
    assert mean["red_objects"][0] - mean["red_objects"][1] > mean["day"][0] - mean["day"][1] + 5
    assert lower["lava_ground"][0] > 2 * lower["lava_ground"][2]
    assert lower["sand_ground"][0] > lower["day"][0] + 40
    assert mean["dusk"][0] > mean["dusk"][2]
    rough = {p: np.abs(np.diff(im.astype(float), axis=1)).mean() for p, im in img.items()}
    assert rough["sensor_noise"] > 2 * rough["day"]
    assert np.abs(img["corrupted"].astype(float) - img["day"]).mean() > 1.0
    assert np.abs(img["rain"].astype(float) - img["day"]).mean() > 10.0


def test_faults_point_the_camera_away_or_black_it_out():
    layout = wall_ahead(5.0)
    with SceneRenderer(layout, "day", SMALL) as scene:
        scene.place(0.0, 0.0, 0.0)
        level = scene.render()
        scene.place(0.0, 0.0, 0.0, pitch=math.radians(-80))
        ground = scene.render()
        scene.place(0.0, 0.0, 0.0, pitch=math.radians(70))
        sky = scene.render()
    sky_blue = lambda im: im[..., 2].astype(float).mean() - im[..., 1].astype(float).mean()  # noqa: E731
    assert sky_blue(sky) > sky_blue(level) > sky_blue(ground)
    black = apply_effects(level, "day", "black", np.random.default_rng(0), SMALL.effects)
    assert luminance(black) < 0.05


# ----------------------------------------------------------------------------------------------
# LiDAR truth
# ----------------------------------------------------------------------------------------------
def scan_truth(layout: Layout, prop: str = "day") -> lidar.Truth:
    from stages.simulate.world import sun_direction

    with SceneRenderer(layout, prop, SMALL) as scene:
        scene.place(0.0, 0.0, 0.0)
        sc = scene.scan(0.0, 0.0, 0.0)
        return lidar.truth(sc, scene.kinds, scene.smooth, sun_direction(prop), SMALL.lidar)


def test_lidar_blocked_at_5_m_and_free_at_7_m():
    near, far = scan_truth(wall_ahead(5.0)), scan_truth(wall_ahead(7.0))
    assert near.range == pytest.approx(5.0, abs=0.01) and near.blocked and near.kind == "wall"
    assert abs(near.bearing_deg) < 1.0
    assert far.range == pytest.approx(7.0, abs=0.01) and not far.blocked


def test_lidar_bearing_sign_and_empty_view():
    left = scan_truth(wall_ahead(4.0, kind="pole", y=1.5))
    assert left.kind == "pole" and left.bearing_deg > 10
    right = scan_truth(wall_ahead(4.0, kind="red_smooth", y=-2.5))
    assert right.bearing_deg < -10 and right.smooth_range < 10
    behind = scan_truth(layout_of(make_obstacle("building", -10.0, 0.0, 0.0, np.random.default_rng(0))))
    assert behind.kind == "none" and behind.range == SMALL.lidar.max_range and not behind.blocked


# ----------------------------------------------------------------------------------------------
# labels
# ----------------------------------------------------------------------------------------------
def truth(rng, bearing=0.0, kind="wall", sun_cos=0.5, smooth=math.inf, kinds=None):
    return lidar.Truth(rng, bearing, kind, kinds if kinds is not None else {kind: rng}, smooth, sun_cos, rng < 6)


def test_labels_on_constructed_scenes():
    lp = LabelParams()
    assert expert_labels(truth(2.0), 0.5, lp) == ["barrier", "obstacle_very_close"]
    assert expert_labels(truth(5.0, kind="building", bearing=20.0, sun_cos=-0.4), 0.5, lp) == [
        "object_left", "shadow", "building_close", "obstacle_close"]
    assert expert_labels(truth(7.0, kind="red_smooth", bearing=-30.0, smooth=7.0), 0.1, lp) == [
        "object_right", "dark", "obstacle_close", "smooth_surface"]
    empty = lidar.Truth(30.0, 0.0, "none", {}, math.inf, math.nan, False)
    assert expert_labels(empty, 0.6, lp) == ["clear"]
    assert "clear" in expert_labels(truth(12.0, kind="pole"), 0.6, lp)


def test_labels_from_a_rendered_scene():
    t = scan_truth(wall_ahead(2.5), prop="night")
    img = render_property(wall_ahead(2.5), "night")
    labels = expert_labels(t, luminance(img), SMALL.labels)
    assert {"barrier", "obstacle_very_close", "dark"} <= set(labels) and "clear" not in labels


# ----------------------------------------------------------------------------------------------
# frames table
# ----------------------------------------------------------------------------------------------
def tiny_paths(layout: Layout, params: ObstacleWorldParams, n: int) -> list[Path]:
    return make_paths(layout, n, params, world_rng(params.seed, layout.world))


def test_frames_parquet_round_trips_with_png_decode(tmp_path):
    params = dataclasses.replace(SMALL, fault_fraction=0.5)
    layout = make_layout("train", dataclasses.replace(params.train, n_obstacles=8, arena_size=30.0),
                         world_rng(0, "train"))
    paths = tiny_paths(layout, params, 2)
    table = frames_mod.render_group(layout, paths, "rain", params, first_id=10)
    assert table.num_rows == 6 and table.column("frame_id").to_pylist() == list(range(10, 16))
    path = artifacts.write_table(table, tmp_path / "frames.parquet", frames_mod.FRAMES_SCHEMA, {"x": 1})
    back = artifacts.read_table(path, frames_mod.FRAMES_SCHEMA)
    assert back.equals(table)
    assert artifacts.read_params(path) == {"x": 1}
    for row in back.to_pylist():
        image = decode_png(row["png"])
        assert image.shape == (64, 64, 3)
        assert luminance(image) == pytest.approx(row["luminance"], abs=1e-5)
        assert row["blocked"] == (row["lidar_range"] < 6.0)
        assert isinstance(row["labels"], list)
    assert any(back.column("fault").to_pylist())


def test_a_frame_that_fails_aborts_naming_it_and_writes_no_table(tmp_path, monkeypatch):
    layout = layout_of(make_obstacle("wall", 8.0, 0.0, 0.0, np.random.default_rng(0)))
    paths = tiny_paths(layout, SMALL, 1)
    calls = {"n": 0}
    real = SceneRenderer.render

    def flaky(self):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("GL context lost")
        return real(self)

    monkeypatch.setattr(SceneRenderer, "render", flaky)
    target = tmp_path / "frames.parquet"
    with pytest.raises(frames_mod.FrameRenderError, match=r"frame 41 .*GL context lost"):
        with artifacts.table_writer(target, frames_mod.FRAMES_SCHEMA) as writer:
            writer.write_table(frames_mod.render_group(layout, paths, "day", SMALL, first_id=40))
    assert not target.exists() and list(tmp_path.iterdir()) == []


NEW_KINDS = ("cone", "fence", "mirror_panel", "crate", "vehicle")


@pytest.mark.parametrize("kind", NEW_KINDS)
def test_test_world_kinds_are_seen_by_lidar_and_camera(kind):
    near, far = scan_truth(wall_ahead(5.0, kind=kind)), scan_truth(wall_ahead(7.0, kind=kind))
    # (a cone narrows: the scan plane at 0.4 m may meet its narrower middle, up to r·0.3 behind the base)
    assert near.kind == kind and near.blocked and near.range == pytest.approx(5.0, abs=0.25)
    assert not far.blocked and far.range == pytest.approx(7.0, abs=0.25)
    seen = render_property(wall_ahead(3.0, kind=kind), "day")
    empty = render_property(layout_of(), "day")
    assert (np.abs(seen.astype(int) - empty.astype(int)).sum(axis=2) > 30).mean() > 0.01


def test_world_ground_material_applies_to_the_properties_that_keep_the_ground():
    layout = dataclasses.replace(layout_of(), ground="asphalt")
    grass, asphalt = render_property(layout_of(), "day"), render_property(layout, "day")
    bottom = slice(48, 64)   # the ground fills the lower part of the frame
    assert asphalt[bottom].mean() < grass[bottom].mean() - 10 or \
        abs(asphalt[bottom, :, 1].mean() - grass[bottom, :, 1].mean()) > 10
    # lava keeps its own ground whatever the world's is
    assert np.array_equal(render_property(layout, "lava_ground"), render_property(layout_of(), "lava_ground"))
