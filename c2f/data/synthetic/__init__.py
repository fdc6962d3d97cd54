"""Synthetic multi-scene pose data: a small ray-casting renderer that writes the 7-Scenes layout.

Why it exists: every test, notebook and the demo need posed images of several scenes of very
different scales (7-Scenes rooms of a few metres, Cambridge-like courtyards of tens of metres)
without downloading anything. Scenes are textured boxes rendered by exact per-pixel ray casting,
so the images obey real projective geometry (parallax, occlusion) and a pose regressor has
something true to learn. What is where:

- :mod:`.camera`: the pinhole camera, the camera frame and pose convention;
- :mod:`.scene`: the world frame, boxes, materials, decals, walk space (:class:`SceneBuilder`);
- :mod:`.textures`: procedural, box-filtered textures; :mod:`.boxes`: slab tests;
- :mod:`.shadow` and :mod:`.raycast`: shadow map, shading and :func:`render_view`;
- :mod:`.layouts`: rooms, hall and outdoor scenes (:func:`build_scene`);
- :mod:`.trajectory`: hand-held camera walks; :mod:`.photometric`: camera response;
- :mod:`.settings`: presets; :mod:`.writer`: :func:`render_dataset` and the files;
- :mod:`.cache`: :func:`ensure_rendered`; :mod:`.seeding`: where randomness comes from.
"""

from c2f.data.synthetic.cache import default_cache_root, ensure_rendered
from c2f.data.synthetic.camera import FOCAL_PER_WIDTH, Camera, look_rotation
from c2f.data.synthetic.layouts import MIN_WALKABLE, SCENE_KINDS, build_scene, scene_name
from c2f.data.synthetic.photometric import Photometric
from c2f.data.synthetic.raycast import View, render_view
from c2f.data.synthetic.scene import FACES, SIDES, Scene, SceneBuilder, Side, WalkSpace, walkable_fraction
from c2f.data.synthetic.settings import MANIFEST_FILE, RENDERER_VERSION, SYNTH_PRESETS, read_manifest, resolve_settings
from c2f.data.synthetic.shadow import ShadowMap
from c2f.data.synthetic.textures import TEXTURES
from c2f.data.synthetic.trajectory import MAX_TURN_PER_FRAME, camera_trajectory, look_targets
from c2f.data.synthetic.writer import (
    INVALID_DEPTH,
    depth_to_millimetres,
    format_pose,
    render_dataset,
    to_uint8,
    write_frame,
)

__all__ = [
    "FACES",
    "FOCAL_PER_WIDTH",
    "INVALID_DEPTH",
    "MANIFEST_FILE",
    "MAX_TURN_PER_FRAME",
    "MIN_WALKABLE",
    "RENDERER_VERSION",
    "SCENE_KINDS",
    "SIDES",
    "SYNTH_PRESETS",
    "TEXTURES",
    "Camera",
    "Photometric",
    "Scene",
    "SceneBuilder",
    "ShadowMap",
    "Side",
    "View",
    "WalkSpace",
    "build_scene",
    "camera_trajectory",
    "default_cache_root",
    "depth_to_millimetres",
    "ensure_rendered",
    "format_pose",
    "look_rotation",
    "look_targets",
    "read_manifest",
    "render_dataset",
    "render_view",
    "resolve_settings",
    "scene_name",
    "to_uint8",
    "walkable_fraction",
    "write_frame",
]
