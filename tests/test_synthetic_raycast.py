"""Ray casting and shading checked against independent math: depth of walls, boxes and floors from
ray-plane intersections, view-independent colour, shadows against explicit shadow rays, and
frustum culling against rendering every box."""

import math

import numpy as np
import pytest

from c2f.data.synthetic import (
    Camera,
    SceneBuilder,
    build_scene,
    camera_trajectory,
    depth_to_millimetres,
    look_rotation,
    raycast,
    render_view,
    textures,
)


def _unit_room(extra_box=None):
    """A 6 × 4 × 3 m room, x ∈ [-3, 3], y ∈ [-2, 2], z ∈ [0, 3], optionally one more box."""
    builder = SceneBuilder("unit_room", "test", outdoor=False)
    grey = builder.material("plaster", [[0.6, 0.6, 0.6], [0.6, 0.6, 0.6]], (0.5, 0.5), grime=0.0)
    builder.add_box((0, 0, 1.5), (6.0, 4.0, 3.0), grey, inside=True)
    if extra_box is not None:
        centre, size, yaw = extra_box
        builder.add_box(centre, size, grey, yaw=yaw)
    return builder.build(shadow_resolution=256)


def _camera_pose(position, yaw=0.0, pitch=0.0, roll=0.0):
    pose = np.eye(4)
    pose[:3, :3] = look_rotation(yaw, pitch, roll)
    pose[:3, 3] = position
    return pose


def test_depth_of_a_wall_faced_along_its_normal_is_its_distance_everywhere():
    camera = Camera.like_7scenes(64, 48)
    view = render_view(_unit_room(), camera, _camera_pose((0.5, 0.3, 1.2)))  # facing +x, the wall at x = 3
    millimetres = depth_to_millimetres(view.depth).astype(int)
    # z-depth (not ray length): the same 2.5 m at the centre and in the corners
    assert abs(millimetres[24, 32] - 2500) <= 1
    assert np.all(np.abs(millimetres - 2500) <= 1)
    # facing -y, the wall at y = -2 from y = 0.3: 2.3 m
    view = render_view(_unit_room(), camera, _camera_pose((0.5, 0.3, 1.2), yaw=-math.pi / 2))
    assert np.all(np.abs(depth_to_millimetres(view.depth).astype(int) - 2300) <= 1)


def test_a_box_occludes_the_wall_at_its_own_depth_also_when_turned():
    camera = Camera.like_7scenes(64, 48)
    pose = _camera_pose((0.5, 0.3, 1.2))
    view = render_view(_unit_room(((2.0, 0.3, 1.2), (0.4, 0.6, 0.6), 0.0)), camera, pose)
    millimetres = depth_to_millimetres(view.depth).astype(int)
    assert abs(millimetres[24, 32] - 1300) <= 1  # front face at x = 1.8
    assert abs(millimetres[0, 0] - 2500) <= 1 and abs(millimetres[47, 63] - 2500) <= 1
    # turned by 30°: along the centre line the entry is min(hx / cos, hy / sin) before the centre
    yaw = math.radians(30)
    expected = 1.5 - min(0.2 / math.cos(yaw), 0.3 / math.sin(yaw))
    view = render_view(_unit_room(((2.0, 0.3, 1.2), (0.4, 0.6, 0.6), yaw)), camera, pose)
    ray = np.linalg.inv(camera.matrix) @ [32, 24, 1]
    # the pixel's ray is slightly off the centre line: intersect it with the turned face exactly
    direction = pose[:3, :3] @ ray
    normal = np.array([-math.cos(yaw), -math.sin(yaw), 0.0])  # the face the camera sees
    face_point = np.array([2.0, 0.3, 1.2]) + 0.2 * normal
    t = np.dot(face_point - pose[:3, 3], normal) / np.dot(direction, normal)
    assert abs(view.depth[24, 32] - t) < 1e-4 and abs(t - expected) < 0.02


def test_floor_depth_of_a_tilted_camera_matches_ray_plane_intersection():
    camera = Camera.like_7scenes(64, 48)
    pose = _camera_pose((-1.0, 0.2, 1.4), yaw=0.3, pitch=math.radians(-35), roll=math.radians(4))
    view = render_view(_unit_room(), camera, pose)
    v, u = np.mgrid[0:48, 0:64]
    rays = np.linalg.inv(camera.matrix) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    world = pose[:3, :3] @ rays
    t = -pose[2, 3] / world[2]  # camera-frame z of each ray is 1, so t is the z-depth
    hit = pose[:3, 3:4] + t * world
    on_floor = (world[2] < 0) & (np.abs(hit[0]) < 2.9) & (np.abs(hit[1]) < 1.9)
    assert on_floor.mean() > 0.3
    rendered = view.depth.ravel()[on_floor]
    np.testing.assert_allclose(rendered, t[on_floor], rtol=1e-5)


@pytest.mark.parametrize("textured", [False, True])
def test_a_surface_point_has_the_same_colour_from_very_different_viewpoints(textured, monkeypatch):
    """Odd image sizes put the optical axis through the centre pixel; both cameras aim it at
    the wall point (3, 0, 1.5), one head-on from 3 m, one from 2.5 m at 37°. Untextured: a plain
    colour without the surface detail (filtered by the footprint, like a texture), so that
    shading alone is compared, exactly."""
    if not textured:
        monkeypatch.setattr(textures, "DETAIL_CONTRAST", 0.0)
    builder = SceneBuilder("unit_room", "test", outdoor=False)
    if textured:
        wall = builder.material("plaster", [[0.8, 0.3, 0.2], [0.2, 0.5, 0.8]], (1.5, 1.0), grime=0.0)
    else:
        wall = builder.material("plaster", [[0.7, 0.5, 0.3], [0.7, 0.5, 0.3]], (1.0, 0.0), grime=0.0)
    builder.add_box((0, 0, 1.5), (6.0, 4.0, 3.0), wall, inside=True)
    builder.add_box((-1.0, 1.2, 0.4), (0.5, 0.5, 0.8), wall)  # a caster, so the light has shadows
    scene = builder.build(light=(-0.5, 0.2, 0.8), shadow_resolution=256)
    camera = Camera.like_7scenes(65, 49)
    head_on = render_view(scene, camera, _camera_pose((0.0, 0.0, 1.5)))
    slanted = render_view(scene, camera, _camera_pose((1.0, -1.5, 1.5), yaw=math.atan2(1.5, 2.0)))
    assert head_on.depth[24, 32] == pytest.approx(3.0) and slanted.depth[24, 32] == pytest.approx(2.5)
    a, b = head_on.rgb[24, 32], slanted.rgb[24, 32]
    if textured:  # texture filtering depends on the footprint, a little
        np.testing.assert_allclose(a, b, atol=0.02)
    else:
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_shadow_map_agrees_with_shadow_rays():
    """Ground points shadowed by one cube, against an explicit ray-box test towards the light."""
    builder = SceneBuilder("shadow", "test", outdoor=True)
    grey = builder.material("plaster", [[0.5, 0.5, 0.5], [0.5, 0.5, 0.5]], (1.0, 0.0), grime=0.0)
    builder.add_box((0, 0, -0.5), (40, 40, 1.0), grey, casts_shadow=False)
    builder.add_box((1.0, -0.5, 1.0), (1.5, 1.0, 2.0), grey, yaw=0.4)
    light = np.array([0.6, 0.3, 0.74])
    scene = builder.build(light=light)
    light = scene.light
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-2.5, 3, 4000), rng.uniform(-3, 1.5, 4000), np.zeros(4000)])
    # exact: does the ray p + s·l (s > 0) enter the turned cube?
    c, s = math.cos(-0.4), math.sin(-0.4)
    rel = points - [1.0, -0.5, 1.0]
    local = np.column_stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1], rel[:, 2]])
    direction = np.array([c * light[0] - s * light[1], s * light[0] + c * light[1], light[2]])
    half = np.array([0.75, 0.5, 1.0])
    t1, t2 = (-half - local) / direction, (half - local) / direction
    near, far = np.minimum(t1, t2).max(1), np.maximum(t1, t2).min(1)
    shadowed = (near <= far) & (far > 0)
    lit = scene.shadow_map.lit(points, np.full(len(points), light[2]))
    assert shadowed.sum() > 200 and (~shadowed).sum() > 200
    assert np.mean((lit < 0.5) == shadowed) > 0.98


def test_frustum_culling_never_removes_a_visible_box(monkeypatch):
    camera = Camera.like_7scenes(64, 48)
    scene = build_scene("courtyard", 1, seed=3)
    poses = camera_trajectory(scene, 6, np.random.default_rng(1))
    culled = [render_view(scene, camera, pose) for pose in poses]
    monkeypatch.setattr(raycast, "_visible_boxes", lambda scene, camera, pose: np.ones(len(scene.centre), bool))
    for pose, view in zip(poses, culled, strict=True):
        full = render_view(scene, camera, pose)
        np.testing.assert_array_equal(view.depth, full.depth)
        np.testing.assert_array_equal(view.rgb, full.rgb)
