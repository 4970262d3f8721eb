"""pack + verify of a ~1 MB agent vs. plain tarfile writing and reading the same files (interleaved)."""
from __future__ import annotations

import tarfile
import tempfile
from pathlib import Path

from agentpkg.client.package import pack_folder, verify_path
from bench.common import Result, compare, interleaved
from tests.factory import mlp_onnx, write_agent


def _plain_tar(folder: Path, out: Path) -> None:
    with tarfile.open(out, "w:gz") as tar:
        for name in ("agent.toml", "policy.onnx", "README.md"):
            tar.add(folder / name, arcname=name)
    with tarfile.open(out, "r:gz") as tar:
        for member in tar:
            tar.extractfile(member).read()


def run() -> list[Result]:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # a wide hidden layer makes the policy ~1.6 MB, the size of a real small policy
        folder = write_agent(tmp / "agent", onnx_bytes=mlp_onnx(5, 2, hidden=50_000))
        size = (folder / "policy.onnx").stat().st_size
        out = tmp / "a.agent"

        def ours():
            result = pack_folder(folder, out)
            verify_path(result.path)

        ours_s, base_s = interleaved(ours, lambda: _plain_tar(folder, tmp / "plain.tgz"), rounds=15)
    return [compare(f"pack+verify {size / 1e6:.1f} MB agent", ours_s, base_s, "tarfile write+read",
                    note="ours also validates the manifest, hashes, checks and runs the ONNX graph")]
