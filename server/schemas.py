"""Request and response bodies of the API (one place for each contract), with OpenAPI examples."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

FINGERS_EXAMPLE = {"index": 0.03, "middle": 0.01, "ring": 0.0, "thumb": 0.27}


class ErrorBody(BaseModel):
    """Every error answer (4xx, 5xx): what was wrong and what to do."""

    detail: str = Field(description="One line: what was wrong and what to do.")
    errors: list[dict] | None = Field(None, description="A 422 of request validation: each field that failed (loc, msg, type).")


class Strict(BaseModel):
    """Request bodies: unknown fields, NaN and coercions refused (``"0.3"`` or ``true`` is
    not a number, ``"yes"`` not a boolean); a JSON integer still counts as a float."""

    model_config = ConfigDict(allow_inf_nan=False, extra="forbid", strict=True)


# ----------------------------------------------------------------------------- health, models
class Health(BaseModel):
    status: Literal["ok"] = "ok"
    version: str
    uptime_s: float


class Ready(BaseModel):
    ready: bool
    model: str
    workers: int
    jobs: dict[str, int]
    predict_waiting: int
    problem: str | None = Field(None, description="Why the server is not ready, when it can say (its job database gone).")


class HandInfo(BaseModel):
    name: str
    identity: str
    n_taxels: int
    n_sensors: int
    n_fingers: int
    fingers: list[str]
    sensors: list[str]
    sensor_finger: list[str]


class ModelInfo(BaseModel):
    name: str = Field(examples=["mtnet"])
    kind: Literal["mtnet"] = "mtnet"
    checkpoint: str
    saved: str | None = None
    k: int = Field(description="Frames in one window.")
    image_height: int
    image_width: int
    hand: HandInfo
    metrics: dict | None = Field(None, description="The checkpoint's recorded evaluation metrics, when it has them.")
    fast_inference: bool = Field(False, description="Whether the frame encoder was compiled at start-up (MTNET_FAST_INFERENCE): "
                                 "single windows and streamed frames then run in bfloat16 where the CPU has it.")


class ModelList(BaseModel):
    models: list[ModelInfo]


class Metrics(BaseModel):
    predict: dict = Field(description="Requests, batches and the histogram of batch sizes of /v1/predict; `feature_cache`: "
                          "the frames whose features are kept, and how many of the frames received were found there "
                          "(`hits`) or encoded (`misses`); null when the cache is off.")
    jobs: dict[str, int]
    workers: int


# ----------------------------------------------------------------------------- predict
#: A 16 x 12 grey PNG in base64: the examples' frames, so that "Try it out" on /docs sends a window the server takes.
GREY_PNG = ("iVBORw0KGgoAAAANSUhEUgAAABAAAAAMCAIAAADkharWAAAALElEQVQoFZXBAQEAAAABIJ433QZV5FHkUeRR5FHkUeRR5FHkUeRR5FHk"
            "UeQxU4QSDYjjU0wAAAAASUVORK5CYII=")


class PredictRequest(Strict):
    frames: list[str] = Field(
        description="K images (PNG, JPEG, ...) as base64 strings (a data: URL prefix is allowed), oldest first.",
        examples=[[GREY_PNG] * 5],
    )
    include_forces: bool = Field(True, description="Return the per-taxel forces (N x 3); false for the summaries only.")


class BatchInfo(BaseModel):
    id: int = Field(description="Batch number since the server started; requests with the same id ran together.")
    size: int = Field(description="How many requests ran in that batch.")


class PredictResponse(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "model": "mtnet", "finger_max": FINGERS_EXAMPLE,
        "contact_prob": {"index_distal": 0.12, "thumb_distal": 0.91},
        "contact": {"index_distal": False, "thumb_distal": True},
        "batch": {"id": 17, "size": 3},
    }]})  # fmt: skip

    model: str
    finger_max: dict[str, float] = Field(description="Largest taxel force magnitude per finger, N.", examples=[FINGERS_EXAMPLE])
    contact_prob: dict[str, float] = Field(description="Contact probability per sensor.")
    contact: dict[str, bool] = Field(description="Per sensor: largest predicted taxel force > the contact threshold (0.05 N).")
    forces: list[list[float]] | None = Field(None, description="(N, 3) per-taxel force, N, in each taxel's frame (normal, shear-u, shear-v).")
    batch: BatchInfo


# ----------------------------------------------------------------------------- jobs
class JobPublic(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "id": "4f0c7d9e2b1a4c3d8e7f6a5b4c3d2e1f", "kind": "video", "state": "running", "progress": 0.42,
        "stage": "predicting", "attempts": 1, "created": 1765600000.0, "started": 1765600001.2, "finished": None,
        "error": None, "filename": "touch.mp4",
        "video": {"fps": 29.97, "frames": 1798, "width": 640, "height": 480, "duration_s": 60.0},
        "reflex": {"threshold": 0.2, "reset_s": 0.5}, "result": None,
        "links": {"self": "/v1/jobs/4f0c...", "events": "/v1/jobs/4f0c.../events", "result": "/v1/jobs/4f0c.../result"},
    }]})  # fmt: skip

    id: str = Field(examples=["4f0c7d9e2b1a4c3d8e7f6a5b4c3d2e1f"])
    kind: str = "video"
    state: Literal["queued", "running", "done", "failed"]
    progress: float = Field(ge=0, le=1)
    stage: str
    attempts: int = Field(description="How many times a worker started it (a restart adds one).")
    created: float
    started: float | None = None
    finished: float | None = None
    error: str | None = Field(None, description="Why it failed.")
    filename: str | None = None
    video: dict | None = Field(None, description="What decoding the upload found: fps, frames, width, height, duration_s, and "
                               "warnings (a list of sentences) where it was accepted with a doubt, as an MPEG-TS stream cut short.")
    reflex: dict | None = None
    result: dict | None = Field(None, description="Summary once done: frames, fps, whether it was resampled to 30 Hz, events.")
    links: dict[str, str]


class JobList(BaseModel):
    jobs: list[JobPublic]
    counts: dict[str, int]


# ----------------------------------------------------------------------------- reflex
# A force magnitude: a negative one is a sign error upstream (signed components belong in `forces`),
# and the reflex would read it as "no touch" without a word.
Magnitude = Annotated[float, Field(ge=0)]


class ReflexRequest(Strict):
    finger_max: list[list[Magnitude]] | None = Field(None, description="(T, F) per-finger force magnitude, N, each >= 0.",
                                                     examples=[[[0.0, 0.0], [0.3, 0.0], [0.0, 0.25]]])
    magnitudes: list[list[Magnitude]] | None = Field(None, description="(T, N) per-taxel force magnitudes of the model's hand, N, each >= 0.")
    forces: list[list[list[float]]] | None = Field(None, description="(T, N, 3) per-taxel force vectors of the model's hand, N "
                                                   "(signed components: normal, shear-u, shear-v).")
    fps: float | None = Field(None, gt=0, description="Frame rate [default 30]; give this or times, not both.")
    times: list[float] | None = Field(None, description="Time stamp of each frame, s.")
    fingers: list[str] | None = Field(None, description="Finger names for finger_max's columns, each once [default: the model's hand's, when F is its finger count; else finger0, finger1, ...]; any names may be given.")
    threshold: float | None = Field(None, ge=0, description="N [default: the server's, 0.2].")
    reset_s: float | None = Field(None, ge=0, description="s [default: the server's, 0.5].")

    model_config = ConfigDict(
        allow_inf_nan=False, extra="forbid", strict=True,
        # the ReflexResponse example is what this one is answered (tests/test_server_api.py sends it)
        json_schema_extra={"examples": [{"finger_max": [[0.0, 0.0], [0.3, 0.0], [0.1, 0.15], [0.0, 0.0]], "fps": 30, "fingers": ["index", "thumb"]}]},
    )  # fmt: skip

    @field_validator("fingers")
    @classmethod
    def _distinct_fingers(cls, names):
        # two columns of one name would give events that cannot be told apart
        first: dict[str, int] = {}
        for i, name in enumerate(names or ()):
            if name in first:
                raise ValueError(f"fingers[{i}] {name!r} repeats fingers[{first[name]}]: give each column its own name")
            first[name] = i
        return names

    @model_validator(mode="after")
    def _one_input(self):
        given = [n for n in ("finger_max", "magnitudes", "forces") if getattr(self, n) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of finger_max, magnitudes, forces (got {', '.join(given) or 'none'})")
        if self.times is not None and self.fps is not None:  # fps was ignored: a caller could think it was used
            raise ValueError("give times or fps, not both")
        return self


class FlickEventOut(BaseModel):
    time: float
    frame: int
    finger: int
    finger_name: str
    force: float = Field(description="The finger's force when it fired, N.")
    peak: float = Field(description="Largest force before it went back below the threshold, N.")


class ReflexResponse(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "events": [{"time": 1 / 30, "frame": 1, "finger": 0, "finger_name": "index", "force": 0.3, "peak": 0.3}],
        "fingers": ["index", "thumb"], "frames": 4, "threshold": 0.2, "reset_s": 0.5,
    }]})  # fmt: skip

    events: list[FlickEventOut]
    fingers: list[str]
    frames: int
    threshold: float
    reset_s: float
    finger_max: list[list[float | None]] | None = Field(None, description="The per-finger curve used, when computed from forces.")
