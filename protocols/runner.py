"""Runs a protocol on the clinic server: modes in turn, repetitions, targets in a seeded order.

The runner tells the patient what to do (the instruction is an event the UI shows; on the mock
the virtual patient also hears it), then segments each trial by the enable switch: the trial
starts when it is pressed and ends when it is released (the completion time, chapter 4). Every
step is an event in the recording (protocol_start, mode, trial_start, press, release,
trial_end, protocol_end), so the metrics need the recording alone. A mode the server does not
have is reported as unavailable, never faked. ``pause``, ``resume`` and ``abort`` act between
trials (a trial in progress is finished or, on abort, ended and marked aborted).

While a trial's switch is held the runner keeps its ticks (the treated arm's time, joint angles
and wrenches) and measures the trial as the report will (``metrics.trial_metrics``), so the
therapist sees each trial's strap force and interaction energy as it ends, beside its mode's
running mean (``results``, ``mode_means``); the report, from the recording, stays the record.
"""

from __future__ import annotations

import asyncio

import numpy as np

from controller import model
from controller import modes as M
from controller.emg.activation import CHECK_WINDOW_S
from controller.errors import InputError
from protocols.spec import Protocol
from controller.trial import Move
from protocols.metrics import trial_metrics
from server.app import rest

PRESS_TIMEOUT_S = 15.0
RELEASE_TIMEOUT_S = 60.0


class ProtocolRunner:
    """``auto_reset``: for headless runs with no therapist: after a fault, once the patient has
    released the enable switch, reset the faults (recorded) and go on with the next trial. With
    a therapist (the UI) the runner pauses on a fault instead and waits for them.
    ``rest_q_rad`` (the mock, with ``auto_reset``): after the reset, bring the arm back to this
    pose as a therapist would, the device carrying it (the pose mode, the mock's switch held):
    a weak patient cannot hold its arm where the brakes stopped it, and the next trial's press
    in manual mode dropped it into the same fault again (p02: 4 trials in a row, each 0.1-0.2 s
    after its press)."""

    def __init__(self, server, protocol: Protocol, seed: int, device_height_m: float, side: str,
                 auto_reset: bool = False, rest_q_rad=None):
        self.server = server
        self.protocol = protocol
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.height = device_height_m
        self.treated_side = side  # the patient's treated arm, whose trials are measured (as the report does)
        self.side = side  # the arm the targets are for: the unaffected one in a bilateral protocol
        if protocol.bilateral:
            self.side = "left" if side == "right" else "right"
        self.state = "idle"
        self.trial: dict | None = None
        self.done_trials = 0
        self.unavailable: list[str] = []
        self._resume = asyncio.Event()
        self._resume.set()
        self._abort = False
        self.auto_reset = auto_reset
        self.rest_q_rad = None if rest_q_rad is None else np.array(rest_q_rad, dtype=float)
        self.faults_seen = 0
        self.pause_reason = ""
        # a protocol belongs to the session it started in (one patient per session)
        self.session_id = getattr(server, "session_id", None)
        self.patient_id = getattr(server, "patient_id", None)
        self.results: list[dict] = []  # per measured trial: RESULT_MEASURES and its labels (``trial_result``)
        self._rows: list | None = None  # the running trial's ticks while its switch is held (t, q, wrench)

    @property
    def active(self) -> bool:
        return self.state in ("running", "paused")

    # ------------------------------------------------------------------ control
    def pause(self, reason: str = "paused by the therapist") -> None:
        if self.state == "running":
            self.state = "paused"
            self.pause_reason = reason
            self._resume.clear()
            self.server.event("protocol_pause", reason=reason)

    def resume(self) -> None:
        if self.state == "paused":
            current = getattr(self.server, "session_id", None)
            if current != self.session_id:
                raise InputError("protocol", f"belongs to session {self.session_id} (patient {self.patient_id}), "
                                             f"not to the open session {current}", "abort it; start it again in this session")
            self.state = "running"
            self.pause_reason = ""
            self._resume.set()
            self.server.event("protocol_resume")

    def abort(self) -> None:
        self._abort = True
        self._resume.set()

    async def _gate(self) -> bool:
        """Between trials: wait while paused; False when aborted."""
        while not self._resume.is_set():
            await self.server.run_for(0.05)  # (real time: a sleep; simulated: time goes on)
        return not self._abort

    # ------------------------------------------------------------------ the run
    def moves(self, target_name: str) -> list:
        """What the (virtual) patient does for one trial."""
        t = self.protocol.target(target_name)
        if self.protocol.kind == "peg":
            pre = t.pose(self.height, self.side, self.protocol.standoff_m)
            deep = t.pose(self.height, self.side, -self.protocol.insert_depth_m)
            return [Move(pre, dwell_s=0.2), Move(deep, duration_s=0.8, dwell_s=0.3), Move(pre, duration_s=0.6),
                    Move(None)]
        free = self.protocol.hand_free
        return [Move(t.pose(self.height, self.side), dwell_s=0.3, hand_free=free), Move(None, hand_free=free)]

    def hole(self, target_name: str) -> tuple[list, list]:
        """A peg target's hole: the point on the plate's face and the unit insertion direction (the
        peg's, the tool's -z), in the arm's world frame."""
        face = self.protocol.target(target_name).pose(self.height, self.side)
        return face[:3, 3].tolist(), (-face[:3, 2]).tolist()

    def target_point(self, target_name: str) -> list:
        """The trial's goal point (m, the arm's world frame): the hole's bottom for a peg, else the target."""
        t = self.protocol.target(target_name)
        depth = -self.protocol.insert_depth_m if self.protocol.kind == "peg" else None
        pose = t.pose(self.height, self.side) if depth is None else t.pose(self.height, self.side, depth)
        return pose[:3, 3].tolist()

    def _params(self, mode: str) -> dict:
        """The gains the therapist last applied for ``mode`` in this session (the mode's defaults if none)."""
        return dict(getattr(self.server, "mode_params", {}).get(mode, {}))

    def mode_means(self, mode: str) -> dict | None:
        """The running mean of each measure over the complete trials of ``mode`` so far (and their count)."""
        done = [r for r in self.results if r["mode"] == mode and r["status"] == "complete"]
        if not done:
            return None
        return {"trials": len(done), **{k: float(np.mean([r[k] for r in done])) for k in RESULT_MEASURES}}

    def _keep_tick(self, row) -> None:
        if self._rows is not None and row[self._enable] > 0.5:
            self._rows.append(row[self._columns])  # 32 numbers a tick: 2.6 MB for a 10 s trial

    def _measure(self, labels: dict) -> None:
        rows, self._rows = self._rows, None
        if not rows or len(rows) < 3:
            return
        a = np.stack(rows)
        t = a[:, 0]
        labels["duration_s"] = float(t[-1] - t[0] + np.median(np.diff(t)))  # press to release, as the report counts it
        m = trial_metrics(self._arm, t, a[:, 1:8], a[:, 8:32].reshape(-1, 4, 6), labels)
        self.results.append(trial_result(m))

    async def run(self) -> dict:
        p, srv = self.protocol, self.server
        self.state = "running"
        layout = srv.layout
        sides = list(layout.sides)
        fields = layout.arm(sides.index(self.treated_side) if self.treated_side in sides else 0)
        self._arm = model.arm(self.treated_side if self.treated_side in sides else sides[0])
        self._enable = fields["enable"]
        self._columns = np.r_[layout.slices["t_s"], fields["q_rad"], fields["wrench"]]  # t, q (7), wrench (24)
        srv.tick_hooks.append(self._keep_tick)
        try:
            return await self._run(p, srv)
        finally:
            srv.tick_hooks.remove(self._keep_tick)
            self._rows = None

    async def _run(self, p: Protocol, srv) -> dict:
        srv.event("protocol_start", protocol=p.name, seed=self.seed, modes=list(p.modes), repetitions=p.repetitions,
                  targets=[t.name for t in p.targets], protocol_kind=p.kind, instructions=list(p.instructions))
        mock = srv.config.device in ("mock", "mock-bilateral")
        if mock and p.kind == "peg" and p.plates:  # the target plates of section 4.2, which the mock's tip meets
            srv.device_call("place_plates", [self.hole(t.name) for t in p.targets])
        if any(m in M.REGISTRY and any(d.source.startswith("emg.") for d in M.get(m).data) for m in p.modes):
            # the electrode check before an EMG mode reads the last seconds of EMG: a rest before the first trial
            await srv.run_for(CHECK_WINDOW_S)
        status = "complete"
        current = None
        for mode, rep, index, name in p.schedule(self.rng):
            if mode in self.unavailable:
                continue
            if mode != current:  # a mode the server cannot run is reported, never faked
                reason = "not built in this version" if mode not in M.REGISTRY else None
                if reason is None:
                    try:
                        srv.set_mode(mode, **self._params(mode))
                    except InputError as e:  # e.g. the EMG mode without an accepted fit for this patient
                        reason = str(e)
                if reason is not None:
                    self.unavailable.append(mode)
                    srv.event("mode_unavailable", mode=mode, reason=reason)
                    continue
                current = mode
                await srv.run_for(0.5)
            if not await self._gate() or self._session_lost():
                status = "aborted"
                break
            await self._trial(mode, rep, index, name, mock)
            await srv.run_for(p.rest_between_s)
        self.state = status if status == "aborted" else "done"
        srv.event("protocol_end", protocol=p.name, status=status, trials=self.done_trials,
                  unavailable=self.unavailable)
        return {"status": status, "trials": self.done_trials, "unavailable": self.unavailable, "seed": self.seed}

    async def _trial(self, mode: str, rep: int, index: int, name: str, mock: bool) -> None:
        srv = self.server
        instruction = f"Target {name}: press and hold the enable button, " + (
            "put the peg into the hole," if self.protocol.kind == "peg" else "touch the target,") + \
            " return your arm to the start, then release the button."
        self.trial = {"mode": mode, "repetition": rep, "index": index, "target": name, "instruction": instruction}
        if self.protocol.kind == "peg":  # what the metrics need to tell whether the peg went in
            self.trial["hole_center_m"], self.trial["hole_axis"] = self.hole(name)
        await self._clear_faults(mock)
        running = (srv.status or {}).get("mode", mode)
        if running != mode:  # changed since (the return to rest; the therapist's hold while paused): the trial's own
            srv.event("mode_restored", mode=mode, was=running)
            srv.set_mode(mode, **self._params(mode))
            await srv.run_for(0.5)
        if any(d.name == "target_m" for d in M.get(mode).data):  # a mode that schedules on the target
            srv.set_mode(mode, data={"target_m": self.target_point(name)}, **self._params(mode))
        srv.event("trial_start", **self.trial)
        if mock:
            srv.device_call("perform", self.moves(name))
        self._rows = []
        pressed = await srv.run_until(lambda s: s.get("enable") == 1.0, PRESS_TIMEOUT_S)
        if not pressed:
            srv.event("trial_end", target=name, mode=mode, repetition=rep, status="no_press")
            self._rows = None
            self.done_trials += 1
            return
        srv.event("press", target=name)
        released = await srv.run_until(lambda s: s.get("enable") == 0.0 or self._abort, RELEASE_TIMEOUT_S)
        ok = released and not self._abort
        if ok:
            srv.event("release", target=name)
        faulted = bool(srv.snapshot().get("faults"))
        status = "fault" if faulted else "complete" if ok else ("aborted" if self._abort else "no_release")
        srv.event("trial_end", target=name, mode=mode, repetition=rep, status=status)
        self._measure({"mode": mode, "target": name, "repetition": rep, "status": status})
        self.done_trials += 1
        self.trial = None
        if faulted:
            self.faults_seen += 1
            if not self.auto_reset:  # the therapist looks, resets, resumes
                codes = srv.snapshot().get("faults") or []
                self.pause(f"paused after a fault in trial {self.done_trials} ({', '.join(codes)}): reset the faults "
                           "on the Device page, then Resume (to carry the arm meanwhile, choose Hold pose, or Bring "
                           f"the arm to rest on the Device page: Resume runs the next trial in {mode} again)")

    def _session_lost(self) -> bool:
        """Its session ended under it (its recording failed): nothing more is run unrecorded."""
        lost = self.session_id is not None and getattr(self.server, "session_id", None) != self.session_id
        if lost:
            self.pause_reason = f"session {self.session_id} ended while the protocol ran: it was aborted"
        return lost

    async def _clear_faults(self, mock: bool) -> None:
        """Headless, after a fault: reset it once the switch is released, then (the mock, with a
        rest pose) bring the arm to rest in the pose mode."""
        srv = self.server
        if not srv.snapshot().get("faults") or not self.auto_reset:
            return
        await srv.run_until(lambda s: s.get("enable") == 0.0, RELEASE_TIMEOUT_S)
        srv.event("auto_reset", faults=srv.snapshot().get("faults"))
        srv.reset()
        await srv.run_for(0.1)
        if not mock or self.rest_q_rad is None or len(srv.layout.sides) != 1 or srv.snapshot().get("faults"):
            return  # (a fault that waits for its cause is still latched: the arm stays braked)
        back = await rest.return_to_rest(srv, hold_switch=True, rest_q_rad=self.rest_q_rad)
        faults = back["faults"]
        if faults:  # the return faulted: reset, and the next trial starts where the arm is
            srv.reset()
            await srv.run_for(0.1)


RESULT_MEASURES = ("force_mean_n", "energy_pos_j", "energy_neg_j", "energy_j", "duration_s")


def trial_result(m) -> dict:
    """What the Protocol page shows of a measured trial (``metrics.TrialMetrics``): the mean
    aggregate strap force (the two cuffs' and the handle's sensors, N, the report's "all"), the
    task's interaction energy (positive, negative and overall, J) and the time the switch was held."""
    pos, neg = m.energy_pos_j.get("total", float("nan")), m.energy_neg_j.get("total", float("nan"))
    t = m.duration_s if m.duration_s is not None else float("nan")
    return {"mode": m.mode, "target": m.target, "repetition": m.repetition, "status": m.status,
            "force_mean_n": m.force_mean_n["all"], "energy_pos_j": pos, "energy_neg_j": neg, "energy_j": pos + neg,
            "duration_s": t}
