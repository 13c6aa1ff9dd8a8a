"""The committed gRPC modules are what grpcio-tools generates from schemas/transdex_serve.proto."""

from __future__ import annotations

from pathlib import Path

import pytest

from transdex.serving import transdex_serve_pb2 as pb

ROOT = Path(__file__).resolve().parents[3]
GENERATED = ("transdex_serve_pb2.py", "transdex_serve_pb2_grpc.py")


def test_the_generated_modules_match_the_proto(tmp_path: Path):
    protoc = pytest.importorskip("grpc_tools.protoc")
    # The command docs/formats/serve.md gives, into tmp_path: the modules' imports name transdex.serving.
    args = [
        "protoc",
        "-Itransdex/serving=schemas",
        f"--python_out={tmp_path}",
        f"--grpc_python_out={tmp_path}",
        "schemas/transdex_serve.proto",
    ]
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(ROOT)
        assert protoc.main(args) == 0
    for name in GENERATED:
        generated = (tmp_path / "transdex" / "serving" / name).read_text()
        assert generated == (ROOT / "transdex" / "serving" / name).read_text(), f"regenerate {name}"


def test_the_service_is_the_documented_one():
    service = pb.DESCRIPTOR.services_by_name["PolicyServer"]
    assert [m.name for m in service.methods] == ["Open", "Reset", "Step", "Close"]
    assert pb.DESCRIPTOR.package == "transdex.serve.v1"
