"""Scene conversion on the real Fetch models, and the markers' placement."""

import mujoco
import numpy as np
import pytest
import viser

from agent.envs import make_env
from agent.goals import goal_space
from scenes.convert import body_meshes, body_poses, geom_rgba, visual_geoms
from scenes.lighting import background_rgb, headlight, headlight_position, model_lights
from scenes.markers import GoalMarkers, protoge_positions, protoge_readout


@pytest.mark.parametrize("env", ["push", "pickandplace", "slide", "reach", "pushandreach"])
def test_every_visual_geom_is_converted_and_no_crosshair(env):
    model = make_env(env).unwrapped.model
    visual = visual_geoms(model)
    mocap_geoms = [g for g in range(model.ngeom) if model.body_mocapid[model.geom_bodyid[g]] >= 0]
    assert mocap_geoms, "Fetch drives its gripper with a mocap crosshair"
    assert not set(mocap_geoms) & set(visual)
    assert len(visual) == model.ngeom - len(mocap_geoms)  # nothing else is dropped
    bodies = body_meshes(model)
    assert sum(b.geom_count for b in bodies) == len(visual)
    names = {b.name for b in bodies}
    assert "table0" in names and "robot0:gripper_link" in names
    assert ("object0" in names) == (env != "reach")
    for b in bodies:
        for part in b.parts:
            assert len(part.mesh.faces) > 0 and part.rgba.shape == (4,)


@pytest.mark.parametrize("env", ["push", "pickandplace", "slide", "reach", "pushandreach"])
def test_geom_colours_are_the_ones_mujoco_draws(env):
    """Every converted geom has the rgba MuJoCo's own scene builder gives it."""
    e = make_env(env)
    e.reset(seed=0)
    model, data = e.unwrapped.model, e.unwrapped.data
    scn = mujoco.MjvScene(model, maxgeom=1000)
    mujoco.mjv_updateScene(
        model,
        data,
        mujoco.MjvOption(),
        mujoco.MjvPerturb(),
        mujoco.MjvCamera(),
        mujoco.mjtCatBit.mjCAT_ALL,
        scn,
    )
    drawn = {
        scn.geoms[k].objid: np.array(scn.geoms[k].rgba)
        for k in range(scn.ngeom)
        if scn.geoms[k].objtype == mujoco.mjtObj.mjOBJ_GEOM
    }
    parts = {p.geom_id: p for b in body_meshes(model) for p in b.parts}
    assert set(parts) == set(visual_geoms(model)) and set(parts) <= set(drawn)
    for g, part in parts.items():
        np.testing.assert_allclose(part.rgba, drawn[g], atol=1e-6, err_msg=f"geom {g}")
    by_name = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g): g for g in parts}
    blue = [0.086, 0.506, 0.767, 1.0]  # Fetch's arm links: rgba over a white material
    np.testing.assert_allclose(geom_rgba(model, by_name["robot0:shoulder_lift_link"]), blue, atol=1e-6)
    if env != "reach":
        np.testing.assert_allclose(geom_rgba(model, by_name["object0"])[:3], [0.2, 0.2, 0.2], atol=1e-6)


def test_lights_are_the_models_and_the_headlight():
    model = make_env("push").unwrapped.model
    lights = model_lights(model)
    directional = [x for x in lights if x.kind == "directional"]
    ambient = [x for x in lights if x.kind == "ambient"]
    assert len(directional) == model.nlight == 1 and len(ambient) == 1
    # light0 shines straight down: viser's directional light sits above the origin.
    np.testing.assert_allclose(np.array(directional[0].position) / 5.0, -model.light_dir[0], atol=1e-9)
    # three.js divides diffuse light by pi; MuJoCo does not.
    assert directional[0].intensity == pytest.approx(np.pi * model.light_diffuse[0].max())
    total_ambient = model.light_ambient[0].max() + model.vis.headlight.ambient[0]
    assert ambient[0].intensity == pytest.approx(np.pi * total_ambient)
    head = headlight(model)
    assert head is not None and head.intensity == pytest.approx(np.pi * model.vis.headlight.diffuse[0])
    # The headlight comes from the camera: placed behind it, relative to where it looks.
    pos = np.array(headlight_position(np.array([2.0, 0.0, 1.0]), np.array([1.0, 0.0, 1.0])))
    np.testing.assert_allclose(pos / np.linalg.norm(pos), [1.0, 0.0, 0.0])
    rgb = background_rgb(model)
    assert rgb is not None and rgb[1] > rgb[0] and rgb[1] > rgb[2]  # Fetch's green skybox


def test_box_colour_and_poses_follow_mjdata():
    e = make_env("push")
    e.reset(seed=0)
    model, data = e.unwrapped.model, e.unwrapped.data
    bodies = body_meshes(model)
    obj = next(b for b in bodies if b.name == "object0")
    # The box is a 5 cm cube; its mesh is in the body frame, centred at 0.
    np.testing.assert_allclose(obj.parts[0].mesh.extents, [0.05, 0.05, 0.05], atol=1e-9)
    ids = np.array([b.body_id for b in bodies])
    before = body_poses(data, ids)
    for _ in range(5):
        e.step(np.array([1.0, 0.0, 0.0, 0.0]))
    after = body_poses(data, ids)
    gripper = [i for i, b in enumerate(bodies) if b.name == "robot0:gripper_link"][0]
    assert after[gripper, 0] > before[gripper, 0] + 0.02  # the gripper moved along +x
    table = [i for i, b in enumerate(bodies) if b.name == "table0"][0]
    np.testing.assert_allclose(after[table], before[table])
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "object0")
    np.testing.assert_allclose(after[[b.name for b in bodies].index("object0"), :3], data.site_xpos[site])


def test_protoge_positions_and_readout():
    g = np.array([1.3, 0.7, 0.425])
    og = goal_space("push", "objgrip")
    np.testing.assert_allclose(protoge_positions(og, og.protoge(g))["gripper"], g + [0, 0, 0.05])
    al = goal_space("push", "all")
    pos = protoge_positions(al, al.protoge(g))
    np.testing.assert_allclose(pos["object"], g)
    np.testing.assert_allclose(pos["gripper"], g + [0, 0, 0.05])
    readout = protoge_readout(al, al.protoge(g))
    # The non-zero part with its values; ALL's zero parts counted, so the label stays short.
    assert readout.startswith("object - gripper = [") and "-0.05" in readout
    zero_dims = al.dim - 9  # all but the object, gripper and object - gripper parts
    assert readout.endswith(f"; the other {zero_dims} dims = 0")
    assert protoge_readout(og, og.protoge(g)) == ""


def test_markers_sit_at_the_goal_and_the_protoge():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        m = GoalMarkers(server.scene)
        space = goal_space("push", "objgrip")
        g = np.array([1.35, 0.8, 0.425])
        m.show_goal(space, goal_space("push", "obj"), g, space.protoge(g))
        assert m.goal.visible and m.ghost.visible and not m.goal2.visible
        np.testing.assert_allclose(m.goal.position, g)
        np.testing.assert_allclose(m.ghost.position, g + [0, 0, 0.05])
        path = np.array([[1.2, 0.7, 0.425], [1.25, 0.72, 0.425], [1.3, 0.75, 0.425]])
        m.show_path(path)
        # One segment per step, each from one point of the path to the next.
        np.testing.assert_allclose(m.path.points, np.stack([path[:-1], path[1:]], axis=1), atol=1e-6)
        m.show_path(None)
        assert m.path is None
        par = goal_space("pushandreach", "objgrip")
        g6 = np.array([1.35, 0.8, 0.425, 1.3, 0.7, 0.6])
        m.show_goal(par, par, g6, par.protoge(g6))
        assert m.goal2.visible and not m.ghost.visible  # the coarse goal has its own gripper target
        np.testing.assert_allclose(m.goal2.position, g6[3:])
        al = goal_space("pickandplace", "all")  # a state goal: the whole state it encodes
        m.show_goal(al, goal_space("pickandplace", "obj"), g, al.protoge(g))
        assert m.ghost_object.visible and m.ghost.visible and m.readout.visible
        np.testing.assert_allclose(m.ghost_object.position, g)
        np.testing.assert_allclose(m.ghost_object.wxyz, (1, 0, 0, 0))  # upright
        ys = sorted(f.position[1] for f in m.ghost_fingers)
        np.testing.assert_allclose(ys, [g[1] - 0.025, g[1] + 0.025])  # PickAndPlace's finger opening
        # PickAndPlace's Protoge opens the fingers: a non-zero part keeps its values in the label.
        assert "fingers = [0.025 0.025]" in m.readout.text and m.readout.text.endswith("dims = 0")
        m.show_goal(space, goal_space("push", "obj"), g, space.protoge(g))
        assert not m.ghost_object.visible  # OBJGRIP says nothing about the rest of the state
        reach = goal_space("reach", "grip")
        m.show_goal(reach, reach, g, g)  # Reach: the red ball is the gripper's target
        np.testing.assert_allclose(m.goal.position, g)
        assert not m.goal2.visible and not m.ghost.visible and not m.readout.visible
    finally:
        server.stop()


def test_the_help_legend_names_the_markers_colours_and_threshold():
    """static/help.md describes the markers by colour: keep it true to scenes.markers."""
    from agent.goals import COARSE_THRESHOLD
    from app.server import HELP
    from scenes import markers

    text = HELP.read_text(encoding="utf-8")
    for words, colour, channel in (
        ("(red ball)", markers.GOAL_COLOR, 0),
        ("(green)", markers.GHOST_COLOR, 1),
        ("blue line", markers.PATH_COLOR, 2),
    ):
        assert words in text and int(np.argmax(colour)) == channel
    assert "(red outline on the table)" in text and int(np.argmax(markers.REGION_COLOR)) == 0
    grey = np.array(markers.START_COLOR)
    assert "**grey square**" in text and np.ptp(grey) == 0
    r, g, b = markers.ACHIEVED_COLOR
    assert "(orange dot)" in text and r > g > b
    assert f"{COARSE_THRESHOLD} m" in text


def test_a_build_stops_adding_once_its_tab_has_closed():
    """A tab closed mid-build: nothing more goes to its dead connection, and `remove` still
    takes away what the build had added."""
    import threading

    from app.scene_cache import SceneCache
    from scenes.viser_scene import MujocoScene

    env_scene = SceneCache().get("push")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        scene, stop = server.scene, threading.Event()
        meshes = []
        real_add = scene.add_mesh_simple

        def add_mesh(*args, **kwargs):
            assert not stop.is_set(), "a mesh was added after the tab closed"
            meshes.append(args[0])
            if len(meshes) == 3:
                stop.set()  # the tab closes while this mesh goes out
            return real_add(*args, **kwargs)

        scene.add_mesh_simple = add_mesh
        built = MujocoScene(scene, env_scene.bodies, env_scene.look, stop=stop)
        total = sum(len(b.parts) for b in env_scene.bodies)
        assert 3 <= len(meshes) < total and built.headlight is None  # no lights either
        built.remove()
        assert built.frames == [] and built._handles == []
        scene.add_mesh_simple = real_add
        whole = MujocoScene(scene, env_scene.bodies, env_scene.look, stop=threading.Event())
        assert len(whole.frames) == len(env_scene.bodies) and whole.headlight is not None
    finally:
        server.stop()
