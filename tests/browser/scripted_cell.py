"""A served app (real uvicorn on a loopback address of its own) whose runs are scripted: the
dashboard tests decide when each run ends and what it says, without a simulated arm.

The runner emits what the real runner emits for the dashboard (steps, the plan's predicted
1-sigma and, when given, its kinematic figures, poses, a line with a server path and one
with an API instruction, the result) and finishes a run only when the test gives it a
permit (:meth:`ScriptedRunner.let_one_finish`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import yaml

from service.api.app import create_app
from service.config import parse_config
from service.run.acceptance import acceptance_verdict, drift_verdict
from service.run.events import Event
from service.uncertainty_basis import predicted_figures, sigma_block
from tests.api.http_fixtures import ThreadServer, free_loopback_address
from tests.api.server_fixtures import FakeClock, canned_result, sim_doc

TOKEN = "scripted-dashboard-token-0123456789"
PREDICTED = {"translation_mm_1sigma": 0.079, "rotation_deg_1sigma": 0.0061}
N_POSES = 4


@dataclass
class ScriptedOutcome:
    state: str
    result: dict | None
    mcap_path: str | None
    error: str | None
    arm: str | None = None


class ScriptedRunner:
    """``run_calibration``'s signature; every run waits for a permit before it ends."""

    def __init__(self, drift_mm: float = 0.059, plan_kinematics: dict | None = None):
        self.permits = threading.Semaphore(0)
        self.started = threading.Event()
        self.drift_mm = drift_mm
        self.plan_kinematics = plan_kinematics  # the planned event's data.kinematics, if any

    def let_one_finish(self) -> None:
        self.permits.release()

    def __call__(self, config, config_text, options, on_event, cancel):
        out_dir = Path(options.out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        mcap = out_dir / f"run-{options.mode}.mcap"
        mcap.write_bytes(b"\x89MCAP0\r\n")
        arm = config.robot
        on_event(Event("step", "bootstrap: small rotations and translations at home",
                       {"step": "bootstrap"}))
        for k in range(1, 13):
            on_event(Event("detection", f"bootstrap {k}: 40 corners", {"step": "bootstrap"}))
        on_event(Event("log", f"the plan waits for approval: POST /calibrations/{out_dir.name}"
                       "/approve within 600 s (run.approval_timeout_s), or cancel",
                       {"step": "plan"}))
        on_event(Event("log", f"contact sheet written (contact sheet {out_dir}/plan-preview.png)",
                       {"step": "plan"}))
        predicted = predicted_figures(PREDICTED, arm.absolute_accuracy_mm,
                                      arm.absolute_accuracy_deg)
        planned = {"step": "plan", "n_poses": N_POSES, "predicted_sigma": PREDICTED,
                   "predicted": predicted.to_json_dict()}
        if self.plan_kinematics is not None:
            planned["kinematics"] = self.plan_kinematics
        on_event(Event("step", f"planned {N_POSES} poses; predicted {predicted.line()}",
                       planned))
        on_event(Event("pose", f"pose 1 of {N_POSES}",
                       {"step": "capture", "pose": 1, "n_poses": N_POSES}))
        self.started.set()
        while not self.permits.acquire(timeout=0.02):
            if cancel.is_set():
                return ScriptedOutcome("cancelled", None, str(mcap), "cancelled",
                                       arm="the arm was stopped where it stood, away from home")
        result = canned_result(config)
        result["uncertainty"]["statistical"] = {
            "translation_mm_1sigma": 0.029, "rotation_deg_1sigma": 0.0031,
            "target_translation_mm_1sigma": 0.05, "target_rotation_deg_1sigma": 0.004}
        result["uncertainty"]["robot_accuracy"] = {"mm": arm.absolute_accuracy_mm,
                                                   "deg": arm.absolute_accuracy_deg}
        result["uncertainty"]["translation_mm_1sigma"] = 0.301
        result["mcap_path"] = str(mcap)
        result["plan"] = {"predicted_sigma": PREDICTED, "n_poses": N_POSES}
        result["sigma"] = sigma_block(result["uncertainty"], PREDICTED)
        v = config.api.verify
        if options.mode == "verify":
            for key in ("accepted", "why"):
                result.pop(key)
            result["drift"] = {"translation_mm": self.drift_mm, "rotation_deg": 0.007,
                               "exceeded": False}
            result["verdict"] = drift_verdict(self.drift_mm, 0.007, v.drift_threshold_mm,
                                              v.drift_threshold_deg)
            on_event(Event("result", result["verdict"]["summary"],
                           {"step": "home", "verdict": result["verdict"]}))
        else:
            result["verdict"] = acceptance_verdict(True, result["why"])
            on_event(Event("result", "accepted", {"step": "home", "accepted": True}))
        return ScriptedOutcome("succeeded", result, str(mcap), None)


class ScriptedCell:
    """The app on a temp database with a :class:`ScriptedRunner`, a fake clock (the scheduler
    ticks when the test says) and a real HTTP server; :meth:`restart` serves a new app on the
    same address and database (a restart of the service). ``sections`` replace top-level
    sections of the config (e.g. ``archive``)."""

    def __init__(self, tmp_path: Path, **sections: dict):
        self.tmp_path = tmp_path
        self.host, self.port = free_loopback_address()
        self.clock = FakeClock()
        self.runner = ScriptedRunner()
        doc = sim_doc(tmp_path, token=TOKEN)
        doc.update(sections)
        self.text = yaml.safe_dump(doc)
        self.config = parse_config(doc, source="cell.yaml")
        self.auth = {"Authorization": f"Bearer {TOKEN}"}
        self.server: ThreadServer | None = None
        self.app = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def start(self) -> ScriptedCell:
        self.app = create_app(self.config, self.text, runner=self.runner, clock=self.clock,
                              scheduler_tick_s=None, bind_host=self.host)
        self.server = ThreadServer(self.app, self.host, self.port).start()
        return self

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None

    def restart(self) -> None:
        self.stop()
        self.start()
