"""A worker backend for fault injection: the simulated pipeline with a delay in every stage *including*
export (artifacts are written half, then the delay, then the rest), a journal of executions, and a hang.

Selected with PLANA3R_PIPELINE=rel_backends:FaultBackend (this folder is on the workers' PYTHONPATH). Knobs:
    PLANA3R_FAULT_STAGE_S      seconds in each stage (default 0)
    PLANA3R_FAULT_JOURNAL      file; one line "start <job> <attempt>" / "publish <job>" per event (O_APPEND)
    PLANA3R_FAULT_HANG_IMAGES  jobs with this many images sleep PLANA3R_FAULT_HANG_S (default 60) in decode
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from jobs.manifest import PIPELINE_STAGES as STAGES
from worker.backends import SimulatedBackend


def _journal(line: str) -> None:
    path = os.environ.get("PLANA3R_FAULT_JOURNAL")
    if path:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            os.write(fd, (line + "\n").encode())
        finally:
            os.close(fd)


class FaultBackend(SimulatedBackend):
    name = "fault-injection"

    def start(self, model, checkpoint, device):
        info = super().start(model, checkpoint, device)
        self.delay = float(os.environ.get("PLANA3R_FAULT_STAGE_S", "0") or 0)
        self.hang_images = int(os.environ.get("PLANA3R_FAULT_HANG_IMAGES", "0") or 0)
        self.hang_s = float(os.environ.get("PLANA3R_FAULT_HANG_S", "60"))
        return info

    def reconstruct(self, images, intrinsics, options, progress, intrinsics_source=None):
        job_id = getattr(progress, "job_id", "?")
        self.job_id = job_id
        _journal(f"start {job_id} {os.getpid()}")
        for stage in STAGES:
            progress(stage, 0.0)
            if stage == "decode" and self.hang_images and len(images) == self.hang_images:
                time.sleep(self.hang_s)
            if self.delay:
                time.sleep(self.delay)
        return {"images": images, "intrinsics": intrinsics, "model": options.model}

    def write_artifacts(self, recon, out_dir: Path, options):
        # half the files, a pause (a kill lands here in the "export" stage), then everything
        (out_dir / "result.json").write_text('{"partial": true}')
        if self.delay:
            time.sleep(self.delay)
        super().write_artifacts(recon, out_dir, options)
        _journal(f"artifacts {getattr(self, 'job_id', '?')} {os.getpid()}")
