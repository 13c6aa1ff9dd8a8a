"""The gRPC policy server of ``transdex serve`` (service ``PolicyServer`` of schemas/transdex_serve.proto).

Example::

    served = ServedPolicy.load("runs/pour/policy.pt")
    with PolicyServer(served, ServeConfig(port=50051)) as server:   # serving until the block ends
        ...                                                         # transdex.client.RemotePolicy talks to it

Faults stay with the call that caused them: a message that is not what the session declared gets
INVALID_ARGUMENT with one line naming the field, an unknown or expired session NOT_FOUND, a missing or
wrong token UNAUTHENTICATED, a message over the size limit RESOURCE_EXHAUSTED (gRPC's own check), and any
other failure INTERNAL with one line (the traceback goes to the log); the other sessions go on. A session
without a call for ``session_timeout_s`` is freed. ``stop`` refuses new calls and lets running ones finish.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import logging
import math
import secrets
import threading
import time
from collections import Counter
from collections.abc import Callable
from concurrent import futures
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import grpc

from formats.errors import ConfigError
from transdex.serving import transdex_serve_pb2 as pb
from transdex.serving import transdex_serve_pb2_grpc as pb_grpc
from transdex.serving.session import ServedPolicy, Session, chunk_message
from transdex.serving.wire import WireError

logger = logging.getLogger(__name__)

TOKEN_METADATA = "authorization"  # value "Bearer <token>", as HTTP's


@dataclass(frozen=True)
class ServeConfig:
    """How ``PolicyServer`` listens and what it allows."""

    host: str = "127.0.0.1"  # loopback: nothing off this machine reaches the server unless told otherwise
    port: int = 50051  # 0: any free port (``PolicyServer.port`` tells which)
    token: str | None = None  # a shared secret every call must carry (TOKEN_METADATA)
    max_message_bytes: int = 16 * 2**20  # two 640x480 cameras with colour are ~3.7 MB a frame
    session_timeout_s: float = 30.0
    max_sessions: int = 16
    workers: int = 8  # calls served at once
    grace_s: float = 5.0  # stop: how long running calls may take to finish

    def __post_init__(self) -> None:
        for name in ("max_message_bytes", "max_sessions", "workers"):
            if getattr(self, name) < 1:
                raise ConfigError(name, f"{getattr(self, name)}, expected >= 1")
        if not 0 <= self.port <= 65535:
            raise ConfigError("port", f"{self.port}, expected 0..65535")
        if self.session_timeout_s <= 0 or self.grace_s < 0:
            raise ConfigError(
                "session_timeout_s", f"{self.session_timeout_s} (grace {self.grace_s}), expected > 0"
            )
        if self.token is not None and not self.token:
            raise ConfigError("token", "empty, expected a shared secret or none")

    @property
    def loopback(self) -> bool:
        try:
            return self.host == "localhost" or ipaddress.ip_address(self.host).is_loopback
        except ValueError:  # a host name: it may resolve to anything
            return False


class _Refused(Exception):
    def __init__(self, code: grpc.StatusCode, detail: str):
        super().__init__(detail)
        self.code, self.detail = code, detail


class JsonLog:
    """One JSON object per line: every call (rpc, session, status, milliseconds) and session event."""

    def __init__(self, path: Path | None):
        self._file: TextIO | None = (
            path.open("a", encoding="utf-8", buffering=1) if path is not None else None
        )
        self._lock = threading.Lock()

    def write(self, event: str, **fields: Any) -> None:
        line = json.dumps({"t": round(time.time(), 6), "event": event, **fields}, sort_keys=True)
        with self._lock:
            if self._file is not None:
                self._file.write(line + "\n")

    def close(self) -> None:
        with self._lock:  # a last expiry may still be logging
            if self._file is not None:
                self._file.close()
                self._file = None


class _Service(pb_grpc.PolicyServerServicer):
    def __init__(self, served: ServedPolicy, config: ServeConfig, log: JsonLog):
        self.served, self.config, self.log = served, config, log
        self.sessions: dict[str, Session] = {}
        self.lock = threading.Lock()
        self.calls: Counter[str] = Counter()  # status code name -> calls answered with it
        self.frames = self.dropped = 0  # frames stepped, stale frames dropped, over all sessions

    def Open(self, request: pb.OpenRequest, context: grpc.ServicerContext) -> pb.OpenReply:
        def open_session() -> pb.OpenReply:
            if request.mode not in (pb.MODE_OBSERVATION, pb.MODE_RAW):
                raise WireError(f"mode: {request.mode}, expected MODE_OBSERVATION or MODE_RAW")
            raw = request.mode == pb.MODE_RAW
            session = Session(self.served, raw, request.seed, request.action_steps or None, request.rig_json)
            session_id = secrets.token_hex(8)
            with self.lock:
                if len(self.sessions) >= self.config.max_sessions:
                    raise _Refused(
                        grpc.StatusCode.RESOURCE_EXHAUSTED,
                        f"{len(self.sessions)} sessions open, the server's limit (max_sessions)",
                    )
                self.sessions[session_id] = session
            self.log.write("open", session=session_id, mode=pb.Mode.Name(request.mode), seed=request.seed)
            return self.served.open_reply(session_id, session.policy.action_steps, session.rig)

        return self._answer("Open", "", context, open_session)

    def Reset(self, request: pb.ResetRequest, context: grpc.ServicerContext) -> pb.ResetReply:
        def reset() -> pb.ResetReply:
            self._session(request.session_id).reset(request.seed)
            return pb.ResetReply()

        return self._answer("Reset", request.session_id, context, reset)

    def Step(self, request: pb.StepRequest, context: grpc.ServicerContext) -> pb.StepReply:
        def step() -> pb.StepReply:
            session = self._session(request.session_id)
            t = request.timestamp_s
            if not math.isfinite(t):
                raise WireError(f"timestamp_s: {t}, expected a finite time")
            kind = request.WhichOneof("frame")
            if kind != ("raw" if session.raw else "observation"):
                raise WireError(
                    f"frame: {kind}, expected {'raw' if session.raw else 'observation'} (the session's mode)"
                )
            if session.raw:
                readings = session.readings(request.raw, t)  # checked before the session's turn
                result = session.step(t, lambda: session.raw_frame(readings))
            else:
                frame = session.observation(request.observation)
                result = session.step(t, lambda: frame)
            session.touched = time.monotonic()
            with self.lock:
                self.dropped += result.dropped
                self.frames += not result.dropped
            reply = pb.StepReply(dropped=result.dropped, dropped_frames=session.dropped)
            if result.chunk is not None:
                reply.chunk.CopyFrom(chunk_message(result.chunk, t, self.served.convert.fps))
            return reply

        return self._answer("Step", request.session_id, context, step)

    def Close(self, request: pb.CloseRequest, context: grpc.ServicerContext) -> pb.CloseReply:
        def close() -> pb.CloseReply:
            session = self._session(request.session_id)
            with self.lock:
                self.sessions.pop(request.session_id, None)
            self.log.write(
                "close", session=request.session_id, frames=session.frames, dropped=session.dropped
            )
            return pb.CloseReply(frames=session.frames, dropped_frames=session.dropped)

        return self._answer("Close", request.session_id, context, close)

    def expire(self) -> None:
        """Free the sessions idle for longer than the timeout (a client that stalled or went away)."""
        deadline = time.monotonic() - self.config.session_timeout_s
        with self.lock:
            stale = [key for key, session in self.sessions.items() if session.touched < deadline]
            for key in stale:
                session = self.sessions.pop(key)
                self.log.write("expire", session=key, frames=session.frames, dropped=session.dropped)
                logger.info("session %s expired after %d frames", key, session.frames)

    def count(self, code: str) -> None:
        with self.lock:
            self.calls[code] += 1

    def summary(self) -> dict[str, Any]:
        """Frames answered and dropped, and calls per status code, since the start."""
        with self.lock:
            return {"frames": self.frames, "dropped": self.dropped, "calls": dict(sorted(self.calls.items()))}

    def _session(self, session_id: str) -> Session:
        with self.lock:
            session = self.sessions.get(session_id)
        if session is None:
            raise _Refused(
                grpc.StatusCode.NOT_FOUND, f"session {session_id!r}: none open (closed or expired)"
            )
        session.touched = time.monotonic()
        return session

    def _answer(self, rpc: str, session: str, context: grpc.ServicerContext, call: Callable[[], Any]) -> Any:
        """The call's reply, or its failure as a status with one line; every call logged."""
        started = time.perf_counter()
        code, detail = grpc.StatusCode.OK, ""
        try:
            return call()
        except _Refused as refused:
            code, detail = refused.code, refused.detail
        except WireError as error:
            code, detail = grpc.StatusCode.INVALID_ARGUMENT, str(error)
        except (
            Exception
        ) as error:  # a bug, or a frame the pipeline cannot handle: this call fails, not the server
            logger.exception("%s failed", rpc)
            code, detail = grpc.StatusCode.INTERNAL, f"{type(error).__name__}: {error}"
        finally:
            ms = (time.perf_counter() - started) * 1e3
            self.count(code.name)
            self.log.write("call", rpc=rpc, session=session, code=code.name, ms=round(ms, 3), detail=detail)
        context.abort(code, detail.splitlines()[0] if detail else code.name)


class _TokenCheck(grpc.ServerInterceptor):
    """Every call must carry the shared token; compared in constant time."""

    def __init__(self, token: str, service: _Service):
        self.expected = f"Bearer {token}".encode()
        self.service = service

        def deny(request: bytes, context: grpc.ServicerContext) -> None:
            context.abort(
                grpc.StatusCode.UNAUTHENTICATED, f"missing or wrong token ({TOKEN_METADATA} metadata)"
            )

        self._deny = grpc.unary_unary_rpc_method_handler(deny)

    def intercept_service(self, continuation: Callable, details: grpc.HandlerCallDetails) -> Any:
        given = dict(details.invocation_metadata or ()).get(TOKEN_METADATA, "")
        if hmac.compare_digest(given.encode() if isinstance(given, str) else given, self.expected):
            return continuation(details)
        self.service.count("UNAUTHENTICATED")
        self.service.log.write("call", rpc=details.method, code="UNAUTHENTICATED")
        return self._deny


class PolicyServer:
    """Serves one policy over gRPC; ``start`` binds and returns, ``stop`` drains."""

    def __init__(
        self, served: ServedPolicy, config: ServeConfig = ServeConfig(), json_log: Path | None = None
    ):
        self.served, self.config = served, config
        self.log = JsonLog(json_log)
        self.service = _Service(served, config, self.log)
        self._executor = futures.ThreadPoolExecutor(max_workers=config.workers, thread_name_prefix="serve")
        self._server = grpc.server(
            self._executor,
            interceptors=[_TokenCheck(config.token, self.service)] if config.token else [],
            options=[
                ("grpc.max_receive_message_length", config.max_message_bytes),
                ("grpc.max_send_message_length", config.max_message_bytes),
                ("grpc.so_reuseport", 0),  # a port in use is an error, not a second server sharing it
            ],
        )
        pb_grpc.add_PolicyServerServicer_to_server(self.service, self._server)
        self._stopped = threading.Event()
        self._reaper = threading.Thread(target=self._reap, name="serve-sessions", daemon=True)
        self.port = 0

    def start(self) -> int:
        """Bind and serve in the background; returns the port."""
        address = f"{self.config.host}:{self.config.port}"
        try:
            self.port = self._server.add_insecure_port(address)
        except RuntimeError:
            self.port = 0
        if not self.port:
            raise ConfigError(
                "port", f"cannot listen on {address} (in use, or not an address of this machine)"
            )
        if not self.config.loopback and self.config.token is None:
            logger.warning(
                "serving on %s without a token: anyone who reaches it can drive the policy", address
            )
        self._server.start()
        self._reaper.start()
        self.log.write("start", host=self.config.host, port=self.port, policy=self.served.name)
        return self.port

    def stop(self, grace_s: float | None = None) -> dict[str, Any]:
        """Refuse new calls, let running ones finish (``grace_s``, default the config's), free everything;
        returns ``_Service.summary``."""
        before = set(threading.enumerate())
        self._server.stop(self.config.grace_s if grace_s is None else grace_s).wait()
        # grpc's stop starts a thread that cancels the calls left at the grace's end; once the stop is done
        # it only has to wake and return, but on a loaded machine it may not have yet: join it, so that stop
        # returns with none of the server's threads left.
        for thread in set(threading.enumerate()) - before:
            if thread.name.endswith("(cancel_all_calls_after_grace)"):
                thread.join()
        # A call cancelled at the grace's end keeps running in its worker; wait for it, so that no
        # policy step is still inside torch when the process exits.
        self._executor.shutdown(wait=True)
        self._stopped.set()
        # The reaper's target (a bound method) holds this server and its model: a reaper left to finish
        # during the interpreter's exit dropped them there, and a thread freeing a tensor then is killed
        # inside torch's code, which aborts the process ("terminate called").
        if self._reaper.is_alive():
            self._reaper.join()
        summary = self.service.summary()
        self.log.write("stop", **summary)
        self.log.close()
        return summary

    def _reap(self) -> None:
        period = min(1.0, self.config.session_timeout_s / 4)
        while not self._stopped.wait(period):
            self.service.expire()

    def __enter__(self) -> PolicyServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
