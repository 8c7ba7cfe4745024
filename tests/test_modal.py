"""Long jobs as they run in the UI: the worker thread, the timer that updates the progress bar
and the panel's progress line, Esc that cancels mid-job leaving the scene as it was, and the
redo panel that never reruns a long job synchronously.

Headless bpy has no event loop: Blender never delivers a timer tick or a key press. So these
tests set the window manager's `meshflow_modal_headless` property (operators then start the
same modal run the UI starts: native_job.runs_modal), take the running operator from the
window's `modal_operators` (the real instance Blender holds), and deliver the events
themselves, calling its `modal()` with an event of type TIMER or ESC, as Blender's event loop
would. The panel's progress lines are read from the dictionaries the panel draws from, in the
modules Blender loaded from the installed extension."""
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import ADDON_MODULE, undo_context
from test_addon import make_object, sampled_ellipsoid_points, set_model

TIMER = SimpleNamespace(type="TIMER", value="NOTHING")
ESC = SimpleNamespace(type="ESC", value="PRESS")


@pytest.fixture
def modal(factory_scene):
    """The scene with operators running modal, as in the UI; cleared afterwards."""
    bpy = factory_scene
    bpy.context.window_manager["meshflow_modal_headless"] = True
    yield bpy
    del bpy.context.window_manager["meshflow_modal_headless"]


def running_operator(bpy, idname):
    window = bpy.context.window_manager.windows[0]
    found = [op for op in window.modal_operators if op.bl_idname == idname]
    assert len(found) == 1, [op.bl_idname for op in window.modal_operators]
    return found[0]


def panel_lines():
    return list(sys.modules[ADDON_MODULE + ".operators.native_job"].RUNNING.values())


def tick_until(bpy, operator, done, timeout=600.0):
    """Deliver timer ticks (0.1 s apart, as the operator's timer would) until `done(status)`;
    returns every status and the panel lines seen."""
    statuses, lines = [], []
    deadline = time.perf_counter() + timeout
    while time.perf_counter() < deadline:
        status = operator.modal(bpy.context, TIMER)
        statuses.append(status)
        lines += panel_lines()
        if done(status):
            return statuses, lines
        time.sleep(0.1)
    raise AssertionError(f"no end after {timeout} s: {statuses[-3:]}")


def ring_points(n=20000):
    angles = np.random.default_rng(5).uniform(0, 2 * np.pi, size=(n, 2))
    u, v = angles[:, 0], angles[:, 1]
    return np.stack([(1.0 + 0.4 * np.cos(v)) * np.cos(u), (1.0 + 0.4 * np.cos(v)) * np.sin(u),
                     0.4 * np.sin(v)], axis=1).astype(np.float32)


def test_reconstruct_runs_on_a_worker_with_progress_and_finishes(modal):
    bpy = modal
    set_model(bpy, "")
    source = make_object(bpy, "ring", ring_points())
    assert bpy.ops.meshflow.reconstruct(faces=3000) == {"RUNNING_MODAL"}
    operator = running_operator(bpy, "MESHFLOW_OT_reconstruct")
    # The job runs off the main thread: nothing is created until a tick finds it done.
    assert "ring_meshflow" not in bpy.data.objects
    statuses, lines = tick_until(bpy, operator, lambda status: status != {"PASS_THROUGH"})
    assert statuses[-1] == {"FINISHED"}
    assert panel_lines() == []  # the line goes when the job ends
    percents = [float(line.split(": ")[1].split("%")[0]) for line in lines]
    assert lines and all(line.startswith("Reconstruct: ") and "Esc cancels" in line for line in lines)
    assert percents == sorted(percents), "the panel's progress went back"
    result = bpy.data.objects["ring_meshflow"]
    assert result.get("meshflow_certified") and result["meshflow_genus"] == 1
    assert bpy.context.active_object == result and source.name in bpy.data.objects


def test_esc_cancels_reconstruct_mid_job_and_leaves_the_scene_as_it_was(modal):
    bpy = modal
    set_model(bpy, "")
    source = make_object(bpy, "ring", ring_points())
    before = (set(bpy.data.objects.keys()), set(bpy.data.meshes.keys()), bpy.context.active_object,
              [o.name for o in bpy.context.selected_objects])
    # A long job (a large face budget): Esc comes well before its end.
    assert bpy.ops.meshflow.reconstruct(faces=200_000) == {"RUNNING_MODAL"}
    operator = running_operator(bpy, "MESHFLOW_OT_reconstruct")
    tick_until(bpy, operator, lambda status: operator.progress_line().split(": ")[1] != "0% (Esc cancels)")
    asked = time.perf_counter()
    assert operator.modal(bpy.context, ESC) == {"RUNNING_MODAL"}
    assert "cancelling" in panel_lines()[0]
    statuses, _ = tick_until(bpy, operator, lambda status: status != {"PASS_THROUGH"}, timeout=60)
    stopped = time.perf_counter() - asked
    assert statuses[-1] == {"CANCELLED"}
    after = (set(bpy.data.objects.keys()), set(bpy.data.meshes.keys()), bpy.context.active_object,
             [o.name for o in bpy.context.selected_objects])
    assert after == before and bpy.context.active_object == source
    assert panel_lines() == []
    print(f"reconstruct stopped {stopped:.2f} s after Esc")


def test_esc_cancels_a_batch_and_creates_nothing(modal):
    bpy = modal
    set_model(bpy, "")
    clouds = [make_object(bpy, f"Scan{index}", ring_points() + np.float32(4 * index)) for index in range(3)]
    for cloud in clouds:
        cloud.select_set(True)
    objects = set(bpy.data.objects.keys())
    assert bpy.ops.meshflow.reconstruct(faces=200_000) == {"RUNNING_MODAL"}
    operator = running_operator(bpy, "MESHFLOW_OT_reconstruct")
    operator.modal(bpy.context, ESC)
    statuses, _ = tick_until(bpy, operator, lambda status: status != {"PASS_THROUGH"}, timeout=60)
    assert statuses[-1] == {"CANCELLED"}
    assert set(bpy.data.objects.keys()) == objects and panel_lines() == []


def add_active_ball(bpy):
    """A level-3 icosphere mesh object named "ball", linked to the scene and made active."""
    import bmesh

    mesh = bpy.data.meshes.new("ball")
    bm = bmesh.new()
    bmesh.ops.create_icosphere(bm, subdivisions=3, radius=1.0)
    bm.to_mesh(mesh)
    bm.free()
    ball = bpy.data.objects.new("ball", mesh)
    bpy.context.scene.collection.objects.link(ball)
    bpy.context.view_layer.objects.active = ball
    return ball


def test_esc_stops_the_drop_test_mid_run_and_removes_its_scene(modal, tmp_path):
    bpy = modal
    add_active_ball(bpy)
    scene = bpy.context.window.scene
    scenes = set(bpy.data.scenes.keys())
    report = tmp_path / "ball.json"
    assert bpy.ops.meshflow.drop_test(report_path=str(report), frame_count=48) == {"RUNNING_MODAL"}
    operator = running_operator(bpy, "MESHFLOW_OT_drop_test")
    running = sys.modules[ADDON_MODULE + ".operators.droptest"].RUNNING
    assert "estimated" in running["ball"]  # the estimate is in the panel before the first frame
    lines, frame = [], 0
    while frame < 5:
        assert operator.modal(bpy.context, TIMER) == {"RUNNING_MODAL"}
        lines.append(running["ball"])
        frame = int(lines[-1].split()[1].split("/")[0])
    assert all(line.startswith("frame ") and "/48, " in line and "s/frame" in line and "left (Esc stops)" in line
               for line in lines), lines
    assert operator.modal(bpy.context, ESC) == {"CANCELLED"}
    assert "ball" not in running
    assert set(bpy.data.scenes.keys()) == scenes and bpy.context.window.scene == scene
    assert not report.exists()


def test_the_drop_test_runs_modal_to_its_verdict(modal, tmp_path):
    bpy = modal
    add_active_ball(bpy)
    report = tmp_path / "ball.json"
    assert bpy.ops.meshflow.drop_test(report_path=str(report), frame_count=48) == {"RUNNING_MODAL"}
    operator = running_operator(bpy, "MESHFLOW_OT_drop_test")
    statuses, _ = tick_until(bpy, operator, lambda status: status != {"RUNNING_MODAL"})
    assert statuses[-1] == {"FINISHED"} and report.exists()
    results = sys.modules[ADDON_MODULE + ".operators.droptest"].RESULTS
    assert results["ball"]["status"] == "PASS", results["ball"]["lines"]


def ball(bpy):
    import bmesh

    mesh = bpy.data.meshes.new("ball")
    bm = bmesh.new()
    bmesh.ops.create_icosphere(bm, subdivisions=3, radius=1.0)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new("ball", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


@pytest.mark.parametrize("operator_name, props", [
    ("reconstruct", {"faces": 2000}),
    ("fit", {"time_budget": 2.0}),
    ("make_simulation_ready", {"vertex_count": "2"}),
    ("drop_test", {"frame_count": 4}),
])
def test_no_long_job_reruns_synchronously_from_the_redo_panel(factory_scene, native, tmp_path, operator_name, props):
    """Adjust Last Operation (`is_repeat`) and Repeat Last (`is_repeat_last`) rerun the last
    operator synchronously, in execute(): each long job refuses (native_job.refuse_repeat
    checks both flags), so nothing new appears, at once. Driven through Repeat Last: the
    redo panel's own entry, ed.undo_redo, crashes headless bpy 5.0.1 (it wants a region)."""
    bpy = factory_scene
    set_model(bpy, "")
    if operator_name == "drop_test":
        ball(bpy)
        props = dict(props, report_path=str(tmp_path / "ball.json"))
    else:
        make_object(bpy, "Scan", sampled_ellipsoid_points(native, 3000))
    operator = getattr(bpy.ops.meshflow, operator_name)
    with undo_context(bpy):
        bpy.ops.ed.undo_push(message="before")
        assert operator("EXEC_DEFAULT", True, **props) == {"FINISHED"}
        state = (set(bpy.data.objects.keys()), set(bpy.data.scenes.keys()))
        started = time.perf_counter()
        bpy.ops.screen.repeat_last()
        refused_in = time.perf_counter() - started
    assert (set(bpy.data.objects.keys()), set(bpy.data.scenes.keys())) == state
    assert refused_in < 5.0, refused_in
