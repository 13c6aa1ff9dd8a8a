"""The policy server on a loopback port with a real tiny policy: the same chunks as in-process ``Policy`` in both
modes, the freshness rule, and every fault answered with a status while a healthy client keeps being served."""

from __future__ import annotations

import contextlib
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import numpy as np
import pytest
import yaml
from factories import preset_policy

from formats.dataset_zarr import DatasetReader
from formats.rig import scale_cameras
from transdex import keys
from transdex.client import CameraReading, RemotePolicy, ServerError
from transdex.inference import Policy
from transdex.pipeline.live import LiveObservations
from transdex.pipeline.observations import CameraFrame
from transdex.serving import transdex_serve_pb2 as pb
from transdex.serving.server import PolicyServer, ServeConfig
from transdex.serving.session import ServedPolicy
from transdex.serving.wire import WireError, to_tensor

pytestmark = pytest.mark.usefixtures("one_thread")
LIMIT = 2**20  # the test servers' message limit: ten times a frame of the tiny policy


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory, hold_dataset: Path) -> Path:
    return preset_policy(tmp_path_factory.mktemp("serve") / "policy.pt", hold_dataset)


@pytest.fixture(scope="module")
def served(checkpoint: Path, hold_dataset: Path) -> ServedPolicy:
    return ServedPolicy.load(checkpoint, hold_dataset)


@pytest.fixture(scope="module")
def frames(served: ServedPolicy, hold_dataset: Path) -> list[dict[str, np.ndarray]]:
    """Six observation frames of the dataset's first episode, the policy's keys."""
    episode = DatasetReader.open(hold_dataset).get_episode(0, list(served.observation))
    return [{key: episode[key][i] for key in served.observation} for i in range(6)]


@contextlib.contextmanager
def serving(served: ServedPolicy, **config: object) -> Iterator[PolicyServer]:
    server = PolicyServer(served, ServeConfig(port=0, max_message_bytes=LIMIT, **config))
    server.start()
    try:
        yield server
    finally:
        server.stop(grace_s=0)


@pytest.fixture(scope="module")
def server(served: ServedPolicy) -> Iterator[PolicyServer]:
    with serving(served) as server:
        yield server


def address(server: PolicyServer) -> str:
    return f"127.0.0.1:{server.port}"


def reference(
    served: ServedPolicy, frames: list[dict[str, np.ndarray]], seed: int
) -> list[np.ndarray | None]:
    policy = Policy(served.model, seed=seed)
    return [None if (c := policy.step(f)) is None else c.action for f in frames]


def served_actions(remote: RemotePolicy, frames: list[dict[str, np.ndarray]]) -> list[np.ndarray | None]:
    return [None if (c := remote.step(f, float(i))) is None else c.action for i, f in enumerate(frames)]


def assert_healthy(server: PolicyServer, frames: list[dict[str, np.ndarray]], **client: object) -> None:
    """A fresh client is still served the in-process chunks."""
    with RemotePolicy(address(server), seed=3, **client) as remote:
        got = served_actions(remote, frames[:2])
    np.testing.assert_array_equal(got[0], reference(server.served, frames[:2], 3)[0])


def same(a: list[np.ndarray | None], b: list[np.ndarray | None]) -> bool:
    return all(
        (x is None and y is None) or (x is not None and y is not None and np.array_equal(x, y))
        for x, y in zip(a, b)
    )


def test_observation_mode_gives_the_in_process_chunks(server, served, frames):
    with RemotePolicy(address(server), seed=5) as remote:
        assert (remote.obs_T, remote.pred_T, remote.action_steps) == (2, 4, 4)
        assert remote.info.checkpoint_sha256 and remote.info.policy == "dp3"
        chunk = remote.step(frames[0], 10.0)
        assert chunk.frame_index == 0 and chunk.observation_timestamp_s == 10.0
        np.testing.assert_allclose(chunk.action_timestamps_s, 10.0 + np.arange(1, 5) / served.convert.fps)
        remote.reset()  # a new episode: the same noise again
        assert same(served_actions(remote, frames), reference(served, frames, 5))
        remote.seed = 6
        remote.reset()
        assert same(served_actions(remote, frames), reference(served, frames, 6))


def test_raw_mode_builds_the_frames_with_the_converters_code(server, served, hold_dataset):
    episode = DatasetReader.open(hold_dataset).get_episode(0, [keys.JOINT_POSITIONS, keys.TACTILE_FORCES])
    rng = np.random.default_rng(0)
    readings = []
    for i in range(5):
        images = {
            c.name: CameraReading(
                depth=rng.integers(400, 900, (c.intrinsics.height, c.intrinsics.width)).astype(np.uint16),
                depth_scale_m=c.depth_scale_m,
                timestamp_s=i * 0.1 + 0.004,  # a device 4 ms late: inside convert's gap tolerance
                color=rng.integers(0, 255, (c.intrinsics.height, c.intrinsics.width, 3)).astype(np.uint8),
            )
            for c in served.rig.cameras
        }
        readings.append(
            (
                i * 0.1,
                images,
                episode[keys.JOINT_POSITIONS][i].astype(np.float64),
                episode[keys.TACTILE_FORCES][i],
            )
        )

    live, policy = LiveObservations(served.rig, served.robot, served.convert), Policy(served.model, seed=2)
    expected = []
    for _, images, q, forces in readings:
        link_poses, taxels = live.kinematics(q)
        camera_frames = [CameraFrame(name, r.depth, r.color) for name, r in images.items()]
        frame = live.frame(q, link_poses, taxels, forces, camera_frames)
        chunk = policy.step({key: frame[key] for key in served.observation})
        expected.append(None if chunk is None else chunk.action)

    with RemotePolicy(address(server), seed=2, raw=True) as remote:
        assert [c.name for c in remote.info.cameras] == [c.name for c in served.rig.cameras]
        got = []
        for t, images, q, forces in readings:
            chunk = remote.step_raw(t, images, q, t, forces, t)
            got.append(None if chunk is None else chunk.action)
        assert same(got, expected)

        t, images, q, forces = readings[0]
        late = {name: CameraReading(r.depth, r.depth_scale_m, 5.0, r.color) for name, r in images.items()}
        with pytest.raises(ServerError, match=r"INVALID_ARGUMENT: raw.cameras\[.*\]: timestamp 5.0 is over"):
            remote.step_raw(9.0, late, q, 9.0, forces, 9.0)
        scaled = {name: CameraReading(r.depth, 0.0001, 9.0, r.color) for name, r in images.items()}
        with pytest.raises(ServerError, match=r"depth_scale_m: 0.0001, expected 0.001"):
            remote.step_raw(9.0, scaled, q, 9.0, forces, 9.0)
        on_time = {n: CameraReading(r.depth, r.depth_scale_m, 9.0) for n, r in images.items()}  # no colour
        wild = q.copy()
        wild[3] = 40.0
        with pytest.raises(
            ServerError, match="raw.joint_positions: lbr_iiwa_joint_4 at 40 rad, outside its limits"
        ):
            remote.step_raw(9.0, on_time, wild, 9.0, forces, 9.0)
        with pytest.raises(
            ServerError, match=r"raw.joint_positions: float64 \[22\], expected float64 \[23\]"
        ):
            remote.step_raw(9.0, on_time, q[:22], 9.0, forces, 9.0)
        remote.step_raw(9.0, on_time, q, 9.0, forces, 9.0)  # a frame without colour is served
        assert remote.dropped_frames == 0


def test_a_session_may_bring_its_recalibrated_cameras(server, served, hold_dataset, tmp_path):
    document = scale_cameras(served.rig.document, 2, "recalibrated")  # other intrinsics, same robot
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(document))
    q = DatasetReader.open(hold_dataset).get_episode(0, [keys.JOINT_POSITIONS])[keys.JOINT_POSITIONS][0]
    with RemotePolicy(address(server), raw=True, rig=tmp_path / "rig.yaml") as remote:
        sizes = [(c.width, c.height) for c in remote.info.cameras]
        assert sizes == [(c.intrinsics.width // 2, c.intrinsics.height // 2) for c in served.rig.cameras]
        images = {
            c.name: CameraReading(np.full((h, w), 700, np.uint16), 0.001, 0.0)
            for c, (w, h) in zip(remote.info.cameras, sizes)
        }
        assert (
            remote.step_raw(0.0, images, q.astype(np.float64), 0.0, np.zeros((660, 3), np.float32), 0.0)
            is not None
        )
    (tmp_path / "arm.yaml").write_text(yaml.safe_dump(document | {"table_top_z_m": 0.5}))
    with pytest.raises(ServerError, match="rig_json: table_top_z_m differ from the policy's rig"):
        RemotePolicy(address(server), raw=True, rig=tmp_path / "arm.yaml")
    with pytest.raises(ServerError, match="rig_json: only for MODE_RAW"):
        RemotePolicy(address(server), rig=tmp_path / "rig.yaml")


def test_a_frame_not_newer_than_the_last_answered_is_dropped_and_counted(server, frames):
    with RemotePolicy(address(server)) as remote:
        assert remote.step(frames[0], 1.0) is not None
        assert remote.step(frames[1], 0.5) is None and remote.dropped_frames == 1
        assert remote.step(frames[1], 1.0) is None and remote.dropped_frames == 2  # a duplicate
        remote.step(frames[1], 1.1)
        assert remote.dropped_frames == 2
        remote.reset()  # a new episode starts the clock again
        assert remote.step(frames[0], 0.0) is not None and remote.dropped_frames == 2


@contextlib.contextmanager
def slow_chunks(served: ServedPolicy, gate: threading.Event, seconds: float) -> Iterator[None]:
    """Every chunk of the served model takes ``seconds`` longer; ``gate`` is set when one starts."""
    predict = served.model.predict_from_features

    def slow(*args: object, **kwargs: object) -> object:
        gate.set()
        time.sleep(seconds)
        return predict(*args, **kwargs)

    served.model.predict_from_features = slow
    try:
        yield
    finally:
        del served.model.predict_from_features


def test_the_newest_frame_wins_over_one_waiting(server, served, frames):
    """While frame 1 is stepped, frames 2 and 3 arrive: 3 is stepped, 2 (overtaken) is dropped."""
    results: dict[float, object] = {}
    with RemotePolicy(address(server), action_steps=1) as remote:  # a chunk on every frame stepped

        def send(t: float) -> threading.Thread:
            thread = threading.Thread(target=lambda: results.setdefault(t, remote.step(frames[0], t)))
            thread.start()
            return thread

        gate = threading.Event()
        with slow_chunks(served, gate, 0.5):
            first = send(1.0)
            gate.wait(5)
            second = send(2.0)
            time.sleep(0.1)
            third = send(3.0)
            for thread in (first, second, third):
                thread.join()
        assert results[1.0] is not None and results[2.0] is None and results[3.0] is not None
        assert results[3.0].frame_index == 1 and remote.step(frames[0], 4.0).frame_index == 2


def test_malformed_messages_get_one_line_statuses(server, frames):
    with RemotePolicy(address(server)) as remote:
        bad = {
            "observation.state: float32 [21], expected float32 [22]": frames[0]
            | {keys.STATE: frames[0][keys.STATE][:21]},
            "observation.state: non-finite values": frames[0] | {keys.STATE: np.full(22, np.nan, np.float32)},
        }
        for message, frame in bad.items():
            with pytest.raises(ServerError, match=re.escape(f"INVALID_ARGUMENT: {message}") + "$"):
                remote.step(frame, 1.0)
        with pytest.raises(WireError, match="observation: the frame lacks point_cloud, state"):
            remote.step({}, 1.0)  # refused before sending
        stub = remote.stub
        cases = {
            "keys missing": pb.StepRequest(session_id=remote.session_id, observation=pb.Observation()),
            "expected observation": pb.StepRequest(session_id=remote.session_id, raw=pb.RawFrame()),
            "float64": pb.StepRequest(
                session_id=remote.session_id,
                observation=pb.Observation(arrays={k: to_tensor(v, "float64") for k, v in frames[0].items()}),
            ),
            "bytes for": pb.StepRequest(
                session_id=remote.session_id,
                observation=pb.Observation(
                    arrays={
                        k: pb.Tensor(dtype="float32", shape=v.shape, data=b"\0" * 7)
                        for k, v in frames[0].items()
                    }
                ),
            ),
        }
        for fragment, request in cases.items():
            with pytest.raises(grpc.RpcError) as error:
                stub.Step(request, timeout=5)
            assert (
                error.value.code() == grpc.StatusCode.INVALID_ARGUMENT and fragment in error.value.details()
            )
            assert "\n" not in error.value.details()
        with pytest.raises(grpc.RpcError) as error:
            stub.Step(pb.StepRequest(session_id="nope"), timeout=5)
        assert error.value.code() == grpc.StatusCode.NOT_FOUND
        with pytest.raises(grpc.RpcError) as error:  # bytes that are no StepRequest at all
            remote.channel.unary_unary("/transdex.serve.v1.PolicyServer/Step")(
                b"\xff\xfe\x00garbage", timeout=5
            )
        assert error.value.code() == grpc.StatusCode.INTERNAL and "deserializing" in error.value.details()
        with pytest.raises(grpc.RpcError) as error:  # over the server's message limit
            big = pb.Tensor(dtype="uint8", shape=[2 * LIMIT], data=b"\0" * (2 * LIMIT))
            stub.Step(
                pb.StepRequest(session_id=remote.session_id, observation=pb.Observation(arrays={"x": big})),
                timeout=5,
            )
        assert error.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert remote.step(frames[0], 2.0) is not None  # the session itself goes on
    with pytest.raises(ServerError, match="action_steps 9, expected 1..pred_T"):
        RemotePolicy(address(server), action_steps=9)
    with pytest.raises(ServerError, match="serves another policy than"):
        RemotePolicy(address(server), expect_checkpoint=Path(__file__))
    assert_healthy(server, frames)


def test_two_clients_at_once_get_their_own_sessions(server, served, frames):
    results: dict[int, list] = {}

    def run(seed: int) -> None:
        with RemotePolicy(address(server), seed=seed) as remote:
            results[seed] = served_actions(remote, frames)

    threads = [threading.Thread(target=run, args=(seed,)) for seed in (1, 2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert same(results[1], reference(served, frames, 1)) and same(results[2], reference(served, frames, 2))
    assert not same(results[1], results[2])


def test_a_token_is_required_when_set(served, frames):
    with serving(served, token="s3cret") as server:
        for token in (None, "wrong"):
            with pytest.raises(ServerError, match="UNAUTHENTICATED: missing or wrong token"):
                RemotePolicy(address(server), token=token)
        assert_healthy(server, frames, token="s3cret")
        assert server.service.summary()["calls"]["UNAUTHENTICATED"] == 2


CLIENT = """
import sys
import numpy as np
from transdex.client import RemotePolicy
remote = RemotePolicy(sys.argv[1])
frame = {key: np.zeros(shape, dtype) for key, (shape, dtype) in remote.observation.items()}
print("open", flush=True)
while True:
    remote.step(frame)
"""


def test_a_killed_client_frees_its_session_and_sessions_are_limited(served, frames):
    with serving(served, session_timeout_s=0.5, max_sessions=2) as server:
        client = subprocess.Popen(
            [sys.executable, "-c", CLIENT, address(server)], stdout=subprocess.PIPE, text=True
        )
        try:
            assert client.stdout.readline() == "open\n"
            deadline = time.monotonic() + 30
            # Killed mid-stream, while stepping (on a starved machine it may lose its session first, and exit).
            while server.service.frames < 3 and client.poll() is None and time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            client.kill()
            client.wait()
        with RemotePolicy(address(server)):  # the second of two sessions allowed
            with pytest.raises(ServerError, match="RESOURCE_EXHAUSTED: 2 sessions open"):
                RemotePolicy(address(server))
        deadline = time.monotonic() + 10
        while server.service.sessions and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not server.service.sessions  # the killed client's session expired
        assert_healthy(server, frames)


def test_stop_lets_a_running_call_finish(served, frames):
    with serving(served) as server:
        remote = RemotePolicy(address(server))
        gate, answered = threading.Event(), []
        with slow_chunks(served, gate, 0.3):  # the server is told to stop meanwhile
            caller = threading.Thread(target=lambda: answered.append(remote.step(frames[0], 1.0)))
            caller.start()
            gate.wait(5)
            summary = server.stop(grace_s=5)
            caller.join()
        assert answered and answered[0] is not None and summary["frames"] == 1
        with pytest.raises(ServerError, match="UNAVAILABLE"):
            remote.step(frames[1], 2.0)
        remote.channel.close()


def test_stop_past_the_grace_waits_for_the_cancelled_call_to_leave_the_model(served, frames):
    """A call cancelled at the grace's end still runs in its worker: ``stop`` returns only once no
    worker is left (a process exiting with one inside torch aborted: "terminate called")."""
    others = set(threading.enumerate())  # the module's server has its own workers
    with serving(served) as server:
        remote = RemotePolicy(address(server))
        gate, failures = threading.Event(), []

        def call() -> None:
            try:
                remote.step(frames[0], 1.0)
            except ServerError as error:
                failures.append(str(error))

        with slow_chunks(served, gate, 1.0):
            caller = threading.Thread(target=call)
            caller.start()
            gate.wait(5)
            server.stop(grace_s=0.05)
            assert not [t.name for t in set(threading.enumerate()) - others if t.name.startswith("serve_")]
            caller.join()
        assert failures  # the client saw its call cancelled
        remote.channel.close()


def test_stop_returns_with_no_thread_of_the_server_left(served):
    """The session reaper's thread held the server (its target is a bound method) and so its model: left to
    finish after ``stop``, it could drop them during the interpreter's exit, when a thread freeing a tensor is
    killed in torch's code and the process aborts ("terminate called", 3 of 10 runs of benchmarks/serve.py)."""
    others = set(threading.enumerate())
    for _ in range(5):
        with serving(served) as server:
            pass
        assert not server._reaper.is_alive()
        assert set(threading.enumerate()) - others == set()


def test_an_int8_server_gives_the_in_process_int8_chunks(checkpoint, served, frames, hold_dataset):
    int8 = ServedPolicy.load(checkpoint, hold_dataset, precision="int8")
    with serving(int8) as server, RemotePolicy(address(server), seed=5) as remote:
        got = served_actions(remote, frames)
    assert same(got, reference(int8, frames, 5))
    assert not same(got, reference(served, frames, 5))  # int8 weights, not the fp32 ones
