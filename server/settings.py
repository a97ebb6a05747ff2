"""Server settings: defaults here, overridden by a settings file, then by the
environment (``MTNET_`` + the field name in capitals, e.g. ``MTNET_PORT``),
then by ``mtnet serve`` options.

The settings file is a dotenv-style file of ``MTNET_NAME=value`` lines, given as
``mtnet serve --config FILE`` or ``MTNET_CONFIG=FILE``.
"""

from __future__ import annotations

import ipaddress
import os
from pathlib import Path

from urllib.parse import urlsplit

from pydantic import Field, ValidationError, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

LOOPBACK_NAMES = {"localhost", "ip6-localhost", "ip6-loopback"}


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="MTNET_", extra="ignore")

    # where and who
    host: str = Field("127.0.0.1", description="Interface to bind. Anything but loopback requires a token.")
    port: int = Field(8000, ge=1, le=65535, description="TCP port.")  # not 0: the URLs printed would name it, not the one bound
    token: str | None = Field(None, description="Bearer token; when set, every route requires it.")
    public_url: str | None = Field(None, description="The address users reach this server at, when that is not the one it binds "
                                   "(behind a reverse proxy, or in a container), e.g. https://demo.example.org: "
                                   "mtnet demo's share URL uses it.")
    data_dir: Path = Field(Path("server-data"), description="Uploads, results and the job database live here.")
    checkpoint: Path | None = Field(None, description="MTNet run directory [default: the shipped demo model].")
    torch_threads: int = Field(1, ge=1, description="Threads PyTorch uses for each prediction.")
    fast_inference: bool = Field(False, description="Compile the frame encoder at start-up (torch.compile; bfloat16 where the CPU "
                                 "has it) for a lone window and a streamed frame: a window 1.3x faster in float32 on an AVX2 "
                                 "CPU, 1.8-2.2x in bfloat16 on one with AMX, start-up 15-65 s slower; needs a C++ compiler. Batches and video jobs run as before.")

    # predictions
    max_batch: int = Field(8, ge=1, description="Largest batch of /v1/predict requests run together (1: no batching).")
    max_batch_wait_ms: float = Field(5.0, ge=0, description="How long the first request of a batch waits for others.")
    feature_cache: int = Field(1024, ge=0, description="Frames whose per-frame features /v1/predict keeps (0: none). A client "
                               "sending overlapping windows (frames t-K+1 .. t, then t-K+2 .. t+1) sends each frame K times; "
                               "with the cache each is encoded once. About 1.3 KB a frame for the demo model.")
    predict_queue: int = Field(64, ge=1, description="Predict requests waiting at most; more answer 429.")
    predict_throttle_s: float = Field(0.0, ge=0, description="Pause after each predict batch (tests and demos only).")
    max_image_bytes: int = Field(8 * 1024 * 1024, ge=1, description="Largest body of a /v1/predict request, and largest frame of the live stream (binary or base64).")
    max_image_pixels: int = Field(4096 * 3072, ge=1, description="Most pixels of one frame sent to /v1/predict or the live stream "
                                  "(width x height, read from the image's header before it is decoded): a small file can "
                                  "hold a huge image. The default takes a 12-megapixel photo; the model sees 160 x 120.")
    # every JSON body is parsed holding the GIL (json and pydantic): a 53 MB /v1/reflex body froze the whole server
    # (pages, 3D views, streams) for 30 s and took 1.5 GB; at 8 MiB the stall is about a second
    max_body_bytes: int = Field(8 * 1024 * 1024, ge=1, description="Largest body of any other request but a video upload "
                                "(/v1/reflex): about 250 frames of per-taxel forces; send finger_max or magnitudes for longer ones.")

    # video jobs
    workers: int = Field(1, ge=1, description="Video jobs run at the same time.")
    max_queued_jobs: int = Field(32, ge=1, description="Jobs waiting at most; more answer 503.")
    max_upload_mb: float = Field(200.0, gt=0, description="Largest video upload, enforced while it streams in.")
    max_duration_s: float = Field(600.0, gt=0, description="Longest video accepted.")
    max_width: int = Field(1920, ge=16, description="Largest frame width (of the longer side).")
    max_height: int = Field(1080, ge=16, description="Largest frame height (of the shorter side).")
    job_chunk_frames: int = Field(64, ge=1, description="Frames encoded per progress step of a job.")
    job_threads: int = Field(2, ge=1, description="Threads encoding a job's chunks at the same time (each uses torch_threads).")
    job_max_attempts: int = Field(2, ge=1, description="Starts of a job that ended with the server dying under it (a crash, "
                                  "SIGKILL) before it is failed; a graceful stop does not count.")
    job_throttle_s: float = Field(0.0, ge=0, description="Pause after each chunk of a job (tests and demos only).")
    malloc_arenas: int = Field(2, ge=0, description="glibc malloc arenas at most (0: the C library's default of 8 per core); "
                               "fewer keep the server's resident memory from creeping (server/memory.py).")
    shutdown_grace_s: int = Field(5, ge=0, description="Seconds a stopping server (SIGINT/SIGTERM) waits for open connections "
                                  "(a progress stream, an upload) before it closes them and puts the running job back: "
                                  "under docker stop's 10 s, after which the stop would be a kill.")
    retry_after_s: int = Field(5, ge=1, description="The Retry-After of a 429/503.")

    # reflex defaults (a request may set its own)
    reflex_threshold: float = Field(0.2, ge=0, description="Reflex threshold, N (a job, request or stream may set its own).")
    reflex_reset_s: float = Field(0.5, ge=0, description="Seconds at or below the threshold before a finger is ready again.")

    @field_validator("public_url")
    @classmethod
    def _public_url(cls, v: str | None) -> str | None:
        if v is None or not v.strip():
            return None
        u = urlsplit(v.strip())
        if u.scheme not in ("http", "https") or not u.netloc or u.query or u.fragment:
            raise ValueError(f"public_url must be an http:// or https:// address without a query, like https://demo.example.org (got {v!r})")
        return v.strip().rstrip("/")

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 1024 * 1024)

    def check_access(self) -> None:
        """Refuse a server reachable from other machines without a token."""
        if not is_loopback(self.host) and not self.token:
            raise ValueError(
                f"refusing to serve on {self.host!r} without a token: anything but loopback needs one "
                "(mtnet serve --token T, or MTNET_TOKEN)"
            )


MIN_TOKEN_CHARS = 16


def weak_token_warning(settings: Settings) -> str | None:
    """A warning when a server reachable from other machines has a guessable token."""
    if is_loopback(settings.host) or not settings.token or len(settings.token) >= MIN_TOKEN_CHARS:
        return None
    return (
        f"warning: the token is {len(settings.token)} character(s) long and this server listens on {settings.host}: "
        f"anyone who can reach it could guess it. Use {MIN_TOKEN_CHARS} or more random characters, e.g. "
        "python -c 'import secrets; print(secrets.token_urlsafe(24))' (mtnet demo makes one when none is given)"
    )


def url_host(host: str) -> str:
    """``host`` as the host part of a URL: an IPv6 address in brackets (``http://[::1]:8000``)."""
    try:
        return f"[{host.strip('[]')}]" if ipaddress.ip_address(host.strip("[]")).version == 6 else host
    except ValueError:
        return host


def is_loopback(host: str) -> bool:
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def load_settings(config: str | Path | None = None, **overrides) -> Settings:
    """Defaults < settings file < environment < ``overrides`` (None values ignored)."""
    config = config or os.environ.get("MTNET_CONFIG")
    if config is not None and not Path(config).is_file():
        raise ValueError(f"{config}: settings file not found")
    if config is not None:
        check_settings_file(Path(config))
    kw = {k: v for k, v in overrides.items() if v is not None}
    try:
        return Settings(_env_file=config, **kw) if config else Settings(**kw)
    except ValidationError as exc:  # pydantic's text names neither the variable nor the file it came from
        raise ValueError("; ".join(_setting_error(e, kw, config) for e in exc.errors())) from None


def check_settings_file(path: Path) -> None:
    """Refuse a settings file naming a setting that does not exist: pydantic
    ignores unknown names, so ``MTNET_MAX_BACH=4`` would start the server with
    the default batch and no word. Names without the prefix are left alone (an
    env file may be shared with other programs) unless they are a setting's
    name, which the prefix was most likely forgotten on."""
    from difflib import get_close_matches

    from dotenv import dotenv_values  # pydantic-settings reads the file with it

    fields = {f"MTNET_{name.upper()}" for name in Settings.model_fields} | {"MTNET_CONFIG"}
    problems = []
    for key in dotenv_values(path):
        name = key.upper()
        if name.startswith("MTNET_") and name not in fields:
            close = get_close_matches(name[6:], [f[6:] for f in sorted(fields)], n=1, cutoff=0.75)
            problems.append(f"{key} is not a setting" + (f" (did you mean MTNET_{close[0]}?)" if close else ""))
        elif f"MTNET_{name}" in fields:
            problems.append(f"{key} needs the prefix: MTNET_{name}")
    if problems:
        raise ValueError(f"{path}: " + "; ".join(problems) + " (the settings: docs/server.md)")


def _setting_error(e: dict, overrides: dict, config) -> str:
    name = str(e["loc"][0]) if e.get("loc") else "?"
    env = f"MTNET_{name.upper()}"
    where = ("the command line" if name in overrides else f"{env} in the environment" if env in os.environ
             else f"{env} in {config}" if config else "its default")
    value = e.get("input")
    shown = f" {value!r}" if isinstance(value, (str, int, float)) and len(str(value)) <= 60 else ""
    return f"setting {name}{shown} ({where}): {e['msg']}"
