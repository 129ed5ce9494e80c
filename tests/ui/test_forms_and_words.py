"""The UI's pure parts: numbers typed as text (clinic_ui/forms.py) and the safety state in
words (clinic_ui/words.py)."""

import pytest

from clinic_ui import forms, words
from controller.errors import InputError


@pytest.mark.parametrize("typed, value", [("1e3", 1000.0), (" 1.8 ", 1.8), ("2", 2.0), ("-0", 0.0)])
def test_numbers_are_read_as_typed(typed, value):
    assert forms.parse_number(typed, "x", -1e6, 1e6) == value


@pytest.mark.parametrize("typed, said", [("", "is blank"), ("   ", "is blank"), (None, "is blank"),
                                         ("nan", "not a finite number"), ("inf", "not a finite number"),
                                         ("1,8", "use a dot for decimals"), ("13 kg", "is not a number")])
def test_what_is_not_a_number_is_refused_with_the_field_and_range(typed, said):
    with pytest.raises(InputError, match=said) as e:
        forms.parse_number(typed, "mass_kg", 25, 250, " kg")
    assert e.value.field == "mass_kg" and e.value.allowed == "25 .. 250 kg"


def test_ranges_whole_numbers_and_text_limits():
    with pytest.raises(InputError, match="is 1000 kg"):
        forms.parse_number("1e3", "mass_kg", 25, 250, " kg")
    assert forms.parse_int("1e2", "seed", 0, 10**6) == 100
    with pytest.raises(InputError, match="not a whole number"):
        forms.parse_int("2.5", "seed", 0, 10**6)
    assert forms.check_text("x" * 10, "notes", 10) == "x" * 10
    with pytest.raises(InputError, match="11 characters long; allowed: at most 10 characters"):
        forms.check_text("x" * 11, "notes", 10)


def test_the_banner_names_each_fault_in_words():
    assert words.banner_html({"faults": []}, None) == ""
    status = {"faults": [{"code": "loop_overrun", "message": "5 overruns in 100 ticks"},
                         {"code": "sensor_saturated", "message": "handle Fz 250 N outside -240 .. 240 N"}]}
    b = words.banner_html(status, None, overruns=1203)
    assert "FAULT: device stopped" in b and "the loop missed 1,203 periods: this machine is overloaded" in b
    assert "too much force at a strap" in b and "handle Fz 250 N" in b and "position:fixed" in b
    assert "E-STOP" in words.banner_html({"faults": [{"code": "estop", "message": "pressed (ui)"}]}, None)
    assert words.shown_mode({"mode": "gravity", "faults": status["faults"]}, None) == "stopped"
    assert words.shown_mode({"mode": "gravity", "faults": []}, None) == "gravity"
    assert words.shown_mode({"mode": "gravity", "faults": []}, "loop gone") == "stopped"


def test_a_reset_says_what_it_cleared_and_what_is_still_latched():
    before = [{"code": "estop"}, {"code": "stale_feedback"}]
    said = words.reset_report(before, [{"code": "stale_feedback"}])
    assert said == "reset: cleared estop; still latched: stale_feedback (the device still sends no fresh data)"
    assert words.reset_report([], []) == "reset: cleared nothing (no fault was latched)"


def test_the_return_to_rest_says_who_holds_the_switch_and_why_it_stopped_short():
    assert "hold the enable switch until the arm stops" in words.rest_started(False)
    assert "the mock holds its enable switch" in words.rest_started(True)
    assert words.rest_report({"arrived": True, "stopped": None, "faults": []}).startswith("the arm is at rest")
    said = words.rest_report({"arrived": False, "stopped": "fault", "faults": ["estop"]})
    assert said == "return to rest ended short of rest: a fault stopped it (estop): the arm is braked"
    assert "was the enable switch held?" in words.rest_report({"arrived": False, "stopped": "timeout", "faults": []})


def test_the_status_bar_shows_a_signed_out_page_the_device_never_the_patient():
    snap = {"patient_id": "P-0042", "session_id": 7, "realtime": False, "sim_speed": 1.0,
            "recording_error": "disk full writing var/recordings/P-0042/session-7.mcap"}
    line, public = words.status_lines(snap, "hold", ["estop"], 1000.0, 0)
    assert "P-0042" in line and "session 7" in line and "session-7.mcap" in line
    assert "P-0042" not in public and "mcap" not in public and "Recording failed" in public
    assert "estop" in public and "Simulated time" in public and "x1" in public


def test_the_device_page_gives_each_sensors_force_and_the_faults_in_words():
    wrench = [0.0] * 24
    wrench[6:9] = [3.0, 4.0, 0.0]  # the forearm cuff: 5 N
    wrench[9:12] = [0.0, 0.0, 99.0]  # a torque, not a force
    md = words.device_md([{"code": "estop", "message": "emergency stop pressed (ui)"}], 0, wrench)
    assert "the E-STOP was pressed" in md and "upper arm 0.0, forearm 5.0, handle 0.0, tip 0.0" in md
    assert "**Faults:** none" in words.device_md([], 0, None)


def test_the_patient_screen_calls_the_next_target_over_the_last_success():
    """A called target replaces the last trial's success cue (the rest between trials is shorter
    than the cue), and a stop replaces everything."""
    done = {"kind": "trial_end", "status": "complete", "t_s": 10.0}
    between = words.patient_screen_html("running", None, False, done, False)
    assert "Well done!" in between
    called = words.patient_screen_html("running", {"target": "3"}, False, done, False)
    assert "Target 3" in called and "Press and hold the enable button" in called and "Well done" not in called
    moving = words.patient_screen_html("running", {"target": "3"}, True, done, False)
    assert "Release the button at the end" in moving
    stopped = words.patient_screen_html("running", {"target": "3"}, True, done, True)
    assert "Please relax" in stopped and "Target" not in stopped


def test_the_live_arm_sends_only_what_a_viewer_would_see_change():
    """At rest the sensors' noise (0.2 N) and a joint's jitter (1e-4 rad) send nothing to the
    pages (each message re-renders every page's 3D view; software-rendered, an arm at rest kept a
    page's main thread busy and the E-STOP banner late); a real motion or force is sent."""
    import numpy as np
    import viser

    from clinic_ui.scene import ArmScene
    from controller import model
    from tests.ui.pages import free_port

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        scene = ArmScene(model.arm("right"))
        view = scene.attach(server, key=0)
        q = np.radians([10.0, 20.0, 5.0, 60.0, 0.0, 10.0, 0.0])
        w = np.zeros(24)
        w[2] = 20.0  # the upper arm's strap carrying 20 N
        clock = iter(np.arange(1000) * 0.1)  # one update per 1 / SCENE_HZ
        scene.update(q, w, next(clock))
        arrows, circle = view.forces.points.copy(), view.circle.points.copy()
        rng = np.random.default_rng(1)
        for _ in range(50):
            scene.update(q + rng.normal(0.0, 1e-4, 7), w + rng.normal(0.0, 0.2, 24), next(clock))
        assert np.array_equal(view.forces.points, arrows) and np.array_equal(view.circle.points, circle)
        bent = q + np.radians([0, 0, 0, 3.0, 0, 0, 0])
        t = 5.0  # the last update's time
        scene.update(bent, w, t + 0.05)  # too soon after the last: not sent
        assert np.array_equal(view.circle.points, circle)
        scene.update(bent, w, t + 0.1)  # the elbow bends 3 deg
        assert not np.array_equal(view.circle.points, circle)
        w[2] = 25.0  # 5 N more at the strap: 2 cm more arrow
        scene.update(q, w, t + 0.2)
        moved = np.linalg.norm(view.forces.points - arrows, axis=-1)  # (sensor, base/tip)
        assert moved[0, 1] == pytest.approx(5.0 * 0.004, rel=1e-5) and np.max(np.delete(moved.ravel(), 1)) < 1e-6
    finally:
        server.stop()


def test_the_sign_in_throttle_grows_per_connection_and_per_source_and_never_locks():
    from clinic_ui.access import SignInThrottle

    now = [0.0]
    t = SignInThrottle(clock=lambda: now[0])
    assert t.wait_s(1, "10.0.0.9") == 0.0
    waits = []
    for k in range(5):  # one connection guessing as fast as it is let
        if k:
            now[0] += waits[-1]
        t.failed(1, "10.0.0.9")
        waits.append(t.wait_s(1, "10.0.0.9"))
    assert waits == [0.5, 1.0, 2.0, 4.0, 8.0]
    assert t.wait_s(2, "10.0.0.9") == pytest.approx(0.5)  # the source's 5 free failures are used: a new connection waits too
    assert t.wait_s(3, "10.0.0.7") == 0.0  # another source does not
    now[0] += 600.0
    assert t.wait_s(2, "10.0.0.9") == 0.0  # the window passed: nothing is locked for good
    t.failed(4, "10.0.0.7")
    t.succeeded(4)
    assert t.wait_s(4, "10.0.0.7") == 0.0


def test_the_live_arm_draws_the_accepted_swivel_fit_on_the_elbow_circle():
    """The predicted swivel (here a constant 0.4 rad) drawn where eq. 1.9 puts the elbow for it:
    on the circle, at that swivel by eq. 1.10; hidden without a fit."""
    import numpy as np
    import viser

    from clinic_ui.scene import ArmScene
    from controller import kinematics as K
    from controller import model
    from controller.swivel import Predictor
    from tests.ui.pages import free_port

    arm = model.arm("right")
    fit = Predictor.from_dict({"kind": "constant", "mouth_m": None, "offset_rad": 0.4, "coef": [0, 0, 0, 0],
                               "scale_m": 1.0, "box": [[-9, -9, -9], [9, 9, 9]], "vertical": None,
                               "score_rad": 0.1, "poses": 100})
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        scene = ArmScene(arm)
        view = scene.attach(server, key=0)
        assert not view.predicted.visible
        scene.show_prediction(fit)
        q = np.radians([20.0, 30.0, 10.0, 70.0, 0.0, 0.0, 0.0])
        scene.update(q, np.zeros(24), 0.0)
        fk = K.forward(arm, q)
        marker = np.array(view.predicted.position)
        assert view.predicted.visible
        assert K.swivel_from_points(arm, marker, fk.wrist) == pytest.approx(0.4, abs=1e-6)
        c = K.elbow_circle(arm, fk.wrist)
        assert np.linalg.norm(marker - np.array(c.center_m)) == pytest.approx(c.radius_m, abs=1e-6)
        scene.show_prediction(None)
        assert not view.predicted.visible
    finally:
        server.stop()


def test_the_3d_view_is_drawn_only_on_attached_pages_and_a_late_page_gets_its_state():
    """Item 4: the scene is per page (a page that has not signed in gets none); a page attached
    after the targets and a fit were shown gets them, and its first update draws the arm."""
    import numpy as np
    import viser

    from clinic_ui.scene import ArmScene
    from controller import model
    from controller.swivel import Predictor
    from tests.ui.pages import free_port

    fit = Predictor.from_dict({"kind": "constant", "mouth_m": None, "offset_rad": 0.4, "coef": [0, 0, 0, 0],
                               "scale_m": 1.0, "box": [[-9, -9, -9], [9, 9, 9]], "vertical": None,
                               "score_rad": 0.1, "poses": 100})
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    other = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)  # a second page's scene
    try:
        scene = ArmScene(model.arm("right"))
        q = np.radians([20.0, 30.0, 10.0, 70.0, 0.0, 0.0, 0.0])
        scene.show_targets([[0.3, 0.4, -0.1], [0.1, 0.5, 0.0]])
        scene.show_prediction(fit)
        scene.update(q, np.zeros(24), 0.0)  # nobody attached: nothing drawn, nothing fails
        first = scene.attach(server, key=1)
        assert len(first.targets) == 2 and first.predicted.visible
        scene.update(q, np.zeros(24), 0.1)  # unchanged since the last update, yet drawn for the new page
        assert np.any(first.circle.points != 0.0)
        second = scene.attach(other, key=2)
        scene.update(q, np.zeros(24), 0.2)
        assert np.array_equal(second.circle.points, first.circle.points)
        scene.detach(1)
        assert list(scene.views) == [2]
        scene.detach(1)  # twice: nothing
    finally:
        server.stop()
        other.stop()


def test_the_control_state_is_drawn_once_the_session_folder_is_built_not_recorded_before():
    """A watcher's page signed in while its pages are still being built (the updater's thread
    runs meanwhile): the state is not recorded as shown before the Session folder exists, so
    the built page gets "Watching" and its controls disabled (the race a loaded host showed)."""
    import types

    import viser

    from clinic_ui import updater
    from clinic_ui.access import Access
    from tests.ui.pages import free_port

    access = Access()
    anna, ben = access.connect(1), access.connect(2)
    access.sign_in(1, "anna", "therapist")
    access.sign_in(2, "ben", "therapist")
    ui = types.SimpleNamespace(access=access)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        updater.show_control(ui, ben, "anna")  # signed in, pages not built yet
        assert ben.shown_controlling is None
        g = server.gui
        with g.add_folder("Session") as bar:
            ben.handles["control_md"] = g.add_markdown("")
            ben.handles.update(take=g.add_button("Take control"), ask=g.add_button("Ask for control"),
                               give=g.add_button("Release control"))
        button = g.add_button("Start")
        ben.controls.append(button)
        ben.handles["session"] = bar
        updater.show_control(ui, ben, "anna")
        assert ben.handles["control_md"].content.startswith("**Watching:** anna controls the device")
        assert button.disabled and ben.handles["ask"].visible and not ben.handles["take"].visible
        assert ben.shown_controlling == (False, "anna")
        updater.show_control(ui, anna, None)  # anna's pages not built: nothing recorded for her
        assert anna.shown_controlling is None
    finally:
        server.stop()
