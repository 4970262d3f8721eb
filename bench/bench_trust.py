"""Trust: what signatures cost an install, and what a behaviour certificate costs the registry.

Every figure is next to a baseline measured in the same run (interleaved, the order reversed every
other round; medians, with each side's p25-p75):
- a cold embedded install of a signed package, verified against `trusted-keys.toml` with
  `require_signed=True`, vs the cold install of the same package unsigned;
- certifying the shipped `low_reach_ur5e` on N goals (queue claim, a worker process under rlimits,
  the PyBullet evaluation, the signed certificate) vs the same evaluation run in this process.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

from agentpkg.client.keys import generate
from agentpkg.client.package import load_package
from agentpkg.client.registry import open_registry
from agentpkg.client.settings import get_settings
from agentpkg.client.trust import trust_key
from agentpkg.manifests.package_io.archive import sha256_hex
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.registry_server import certify
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.service import RegistryService
from bench.common import Result, compare

ROOT = Path(__file__).resolve().parent.parent
UR5E = ROOT / "agents" / "low_reach_ur5e"
GOALS = 10
ROUNDS = 7
CERTIFY_ROUNDS = 4


def _cold_install(registry, requirement: str, store: Path, cache: Path, require_signed: bool) -> float:
    shutil.rmtree(store, ignore_errors=True)
    shutil.rmtree(cache, ignore_errors=True)
    start = time.perf_counter()
    registry.install(requirement, require_signed=require_signed)
    return time.perf_counter() - start


def _signature_figures(home: Path) -> list[Result]:
    os.environ["AGENTPKG_HOME"] = str(home)
    os.environ.pop("AGENTPKG_REGISTRY", None)
    settings = get_settings()
    info = generate(settings)
    trust_key(settings.trusted_keys_file, info.public_key, ["bench_*"])
    files = load_package(UR5E).files
    signed = _renamed(files, "bench_signed")
    plain = _renamed(files, "bench_plain")
    with open_registry() as registry:
        registry.register_key(info.public_key, "bench")
        registry.publish(signed, sign=True)
        registry.publish(plain)
        signed_s, plain_s = [], []
        for index in range(ROUNDS):  # interleaved (ABBA): the machine's noise hits both alike
            for signed_run in ((True, False) if index % 2 == 0 else (False, True)):
                if signed_run:
                    signed_s.append(_cold_install(registry, "bench_signed", settings.store_dir, settings.cache_dir,
                                                  True))
                else:
                    plain_s.append(_cold_install(registry, "bench_plain", settings.store_dir, settings.cache_dir,
                                                 False))
    return [compare("install, signed + require_signed", signed_s, plain_s, "unsigned install",
                    note=f"median of {ROUNDS}, cold store and cache, embedded")]


def _renamed(files: dict[str, bytes], name: str) -> bytes:
    text = files["agent.toml"].decode().replace('name = "low_reach_ur5e"', f'name = "{name}"', 1)
    return pack_files({**files, "agent.toml": text.encode()})


def _certificate_figures(folder: Path) -> list[Result]:
    from agentpkg.runtime.certify_eval import reach_pybullet

    folder.mkdir(parents=True)
    (folder / "registry.toml").write_text(f"certify_episodes = {GOALS}\n")
    service = RegistryService(RegistryConfig.for_folder(folder))
    data = pack_files(load_package(UR5E).files)
    service.publish(data)
    worker_s, inline_s = [], []
    try:
        for i in range(CERTIFY_ROUNDS):  # interleaved, the order reversed every other round
            for worker in ((True, False) if i % 2 == 0 else (False, True)):
                start = time.perf_counter()
                if worker:
                    if i:  # the publish queued the first job; later rounds ask again, as `agentpkg certify` does
                        certify.request(service, "low_reach_ur5e", "1.0.0")
                        start = time.perf_counter()
                    assert certify.run_pending(service) == 1
                    worker_s.append(time.perf_counter() - start)
                else:
                    reach_pybullet(UR5E, GOALS, seed=i)
                    inline_s.append(time.perf_counter() - start)
    finally:
        service.close()
    return [compare(f"certify low_reach_ur5e, {GOALS} goals", worker_s, inline_s, "same evaluation in process",
                    scale=1.0, unit="s", note=f"sha256 {sha256_hex(data)[:12]}..., worker process + rlimits + signing")]


def run() -> list[Result]:
    saved = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        try:
            results = _signature_figures(Path(tmp) / "home")
            results += _certificate_figures(Path(tmp) / "registry")
        finally:
            os.environ.clear()
            os.environ.update(saved)
    return results
