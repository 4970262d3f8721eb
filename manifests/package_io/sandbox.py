"""Running an untrusted ONNX model once, in a child process under hard limits on time and memory.

`verify` runs every uploaded policy on sampled inputs. A hostile graph of allowed operators can
still ask onnxruntime for 10^12 elements or hours of CPU, and onnxruntime can crash on a crafted
model; none of that may take the registry or `agentpkg verify` down. So session creation and the
run happen in a child process with rlimits (address space, data, CPU seconds, no core files, no
file writes) and a wall-clock deadline after which it is killed; every way it can end becomes one
problem line.

Cost: a fresh interpreter that imports onnxruntime takes about half a second, too much for every
publish. Instead a helper process (a plain interpreter started with `-I` and a minimal
environment: no tokens or settings of the caller) imports numpy and onnxruntime once and forks a
child per run, which costs milliseconds. Helpers are reused across calls, one caller at a time
each, `MAX_HELPERS` at most (more callers wait), so concurrent verifications from the server's
threads run side by side. The helper reaps every child it forks and kills it at the deadline; the
caller kills and reaps a helper that stops answering, and starts a new one next time.

Only plain data crosses the pipes: a JSON header, the model bytes, raw array bytes with their
dtype and shape; nothing is unpickled. `run_in_process` runs the same thing without a sandbox,
for the benchmark (`bench/bench_verify.py`).
"""
from __future__ import annotations

import atexit
import json
import math
import os
import select
import signal
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agentpkg.manifests.package_io.helper_pool import HelperPool

SECONDS = 20.0  # wall clock for session creation + one sampled run; a policy needs milliseconds
MEMORY_MB = 1024  # address space a run may add to the child's start (numpy + onnxruntime loaded)
MAX_HELPERS = 4  # helpers alive at once: each holds ~100 MB resident
MAX_RESULT_BYTES = 64 * 1024 * 1024  # the largest answer read back from a child
_GRACE = 15.0  # how long past the deadline a helper may take to kill, reap and answer
# plain numeric dtypes only: an array crosses a pipe as dtype name + shape + raw bytes
_DTYPES = ("float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32",
           "uint64", "bool")
_ENV = {"PATH": "/usr/bin:/bin", "LANG": "C.UTF-8", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1"}


@dataclass(frozen=True)
class Limits:
    seconds: float = SECONDS
    memory_mb: int = MEMORY_MB


@dataclass
class RunResult:
    """The model's output on the feeds, or `problem`: why there is none (a message tail)."""

    output: np.ndarray | None = None
    problem: str | None = None


# Framing: every message is a sequence of (8-byte big-endian length, bytes) frames -----------------
def _write_frames(fd: int, *frames: bytes) -> None:
    for frame in frames:
        data = memoryview(struct.pack(">Q", len(frame)) + frame)
        while data:
            data = data[os.write(fd, data):]


def _read_exact(fd: int, size: int, deadline: float | None = None) -> bytes:
    chunks, left = [], size
    while left:
        if deadline is not None:
            wait = deadline - time.monotonic()
            if wait <= 0 or not select.select([fd], [], [], wait)[0]:
                raise TimeoutError
        chunk = os.read(fd, min(left, 1 << 20))
        if not chunk:
            raise EOFError
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def _read_frame(fd: int, deadline: float | None = None, cap: int | None = None) -> bytes:
    (size,) = struct.unpack(">Q", _read_exact(fd, 8, deadline))
    if cap is not None and size > cap:
        raise EOFError
    return _read_exact(fd, size, deadline)


def _encode(model: bytes, feeds: dict[str, np.ndarray], output: str, limits: Limits) -> list[bytes]:
    arrays = [np.ascontiguousarray(a) for a in feeds.values()]
    header = {"output": output, "seconds": limits.seconds, "memory_mb": limits.memory_mb,
              "feeds": [{"name": n, "dtype": str(a.dtype), "shape": list(a.shape)} for n, a in zip(feeds, arrays)]}
    return [json.dumps(header).encode(), model, *(a.tobytes() for a in arrays)]


def _array(meta: dict, data: bytes) -> np.ndarray:
    """An array from plain data (dtype from a fixed list, shape that fits the bytes), never a pickle."""
    if meta.get("dtype") not in _DTYPES:
        raise ValueError(f"unexpected dtype {meta.get('dtype')!r}")
    shape = [int(d) for d in meta["shape"]]
    return np.frombuffer(data, dtype=meta["dtype"]).reshape(shape)


# The caller's side ------------------------------------------------------------------------------
class _Helper:
    def __init__(self):
        # -I: no user site, no PYTHON* variables, not the current folder; agentpkg comes from where it is installed
        bootstrap = "from agentpkg.manifests.package_io.sandbox import _serve; _serve()"
        self.proc = subprocess.Popen([sys.executable, "-I", "-c", bootstrap], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=_ENV, bufsize=0,
                                     cwd="/", close_fds=True)
        try:
            if self.proc.stdin is None or self.proc.stdout is None:  # cannot happen: both are pipes
                raise OSError("the verification helper started without its pipes")
            self.stdin, self.stdout = self.proc.stdin, self.proc.stdout
            self.send([_warm_model()])  # built here, where onnx is loaded: the helper never imports it
        except OSError:
            self.close(kill=True)
            raise

    def send(self, frames: list[bytes]) -> None:
        _write_frames(self.stdin.fileno(), *frames)

    def receive(self, deadline: float) -> tuple[dict, bytes]:
        out = self.stdout.fileno()
        header = json.loads(_read_frame(out, deadline, cap=1 << 20))
        return header, _read_frame(out, deadline, cap=MAX_RESULT_BYTES)

    def close(self, kill: bool = False) -> None:
        if not kill:
            try:
                self.stdin.close()  # EOF: the helper exits on its own
                self.proc.wait(timeout=2)
                return
            except (OSError, subprocess.TimeoutExpired):
                pass
        self.proc.kill()
        self.proc.wait()  # reaped: no zombie


class _Pool(HelperPool[_Helper]):
    """The sandbox's helpers: at most MAX_HELPERS at once."""

    def __init__(self):
        super().__init__(_Helper, MAX_HELPERS)

    def run(self, frames: list[bytes], seconds: float) -> tuple[dict, bytes] | None:
        with self.slots:
            for _ in range(2):
                helper = None
                try:
                    helper = self.take()
                    helper.send(frames)
                    answer = helper.receive(time.monotonic() + seconds + _GRACE)
                except (OSError, EOFError):
                    # it died (killed while idle, out of memory) or could not start: a fresh one tries, once
                    if helper is not None:
                        self.drop(helper)
                    continue
                except (TimeoutError, ValueError, struct.error):
                    if helper is not None:
                        self.drop(helper)  # it hung or answered garbage: refused, not retried
                    return None
                self.give_back(helper)
                return answer
            return None


_pool = _Pool()
atexit.register(_pool.close)


def helper_pids() -> list[int]:
    """The process ids of the live sandbox helpers (for diagnostics and tests)."""
    return _pool.pids()


def run_untrusted(model: bytes, feeds: dict[str, np.ndarray], output: str, limits: Limits = Limits()) -> RunResult:
    """Creates a session for `model` and runs it on `feeds` in a sandboxed child; never raises for the model."""
    answer = _pool.run(_encode(model, feeds, output, limits), limits.seconds)
    if answer is None:
        return RunResult(problem="the verification sandbox's helper process died or stopped answering while "
                                 "running the model; refused")
    header, data = answer
    if header.get("problem"):
        return RunResult(problem=str(header["problem"]))
    try:
        return RunResult(output=_array(header, data))
    except (KeyError, TypeError, ValueError) as error:
        return RunResult(problem=f"the model's output could not be read back ({error}); refused")


def run_in_process(model: bytes, feeds: dict[str, np.ndarray], output: str, limits: Limits = Limits()) -> RunResult:
    """The same run without a sandbox and without limits: for measuring what the sandbox costs."""
    try:
        return RunResult(output=_session_run(model, feeds, output))
    except Exception as error:  # onnxruntime's errors carry no useful type; the message is the diagnosis
        return RunResult(problem=_ort_problem(error))


def _session_run(model: bytes, feeds: dict[str, np.ndarray], output: str) -> np.ndarray:
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    session = ort.InferenceSession(model, sess_options=options, providers=["CPUExecutionProvider"])
    return session.run([output], feeds)[0]


def _ort_problem(error: BaseException) -> str:
    text = (str(error).splitlines() or [type(error).__name__])[0][:300]
    return f"onnxruntime could not run the model on sampled inputs: {text}"


# The helper's side: reads requests on stdin, forks one child per request -----------------------
def _serve() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C in the caller's terminal is the caller's
    # one throwaway session (the caller's first frame) initialises onnxruntime's process-wide state
    # here, once, so that each forked child starts warm: it halves the child's session creation
    try:
        _session_run(_read_frame(0), {"x": np.zeros((1, 1), np.float32)}, "y")
    except (EOFError, OSError):
        return
    while True:
        try:  # the whole request first, so that a bad one cannot leave the stream out of step
            header = json.loads(_read_frame(0))
            model = _read_frame(0)
            raw_feeds = [(f, _read_frame(0)) for f in header["feeds"]]
        except (EOFError, OSError):
            return
        try:
            reply = _supervise(model, {f["name"]: _array(f, data) for f, data in raw_feeds}, header)
        except Exception as error:  # a request this helper cannot run must not end the helper
            reply = {"problem": f"the verification sandbox could not run the request ({error}); refused"}, b""
        _write_frames(1, json.dumps(reply[0]).encode(), reply[1])


def _warm_model() -> bytes:
    """The smallest model (y = relu(x)): it warms each new helper up."""
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("Relu", ["x"], ["y"])], "warm",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 1])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 1])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString()


def _supervise(model: bytes, feeds: dict, header: dict) -> tuple[dict, bytes]:
    seconds, memory_mb = float(header["seconds"]), int(header["memory_mb"])
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns
        os.close(read_end)
        _child(model, feeds, header["output"], seconds, memory_mb, write_end)
    os.close(write_end)
    deadline = time.monotonic() + seconds
    header_bytes = data = None
    late = False
    try:
        header_bytes = _read_frame(read_end, deadline, cap=1 << 20)
        data = _read_frame(read_end, deadline, cap=MAX_RESULT_BYTES)
    except TimeoutError:
        late = True
    except (EOFError, OSError, struct.error):
        pass  # it died before answering: its exit status says how
    finally:
        os.close(read_end)
    status = _reap(pid, deadline if not late else time.monotonic())
    if late:
        return {"problem": _too_slow(seconds)}, b""
    if header_bytes is not None and data is not None and os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0:
        return json.loads(header_bytes), data
    return {"problem": _death(status, seconds, memory_mb)}, b""


def _reap(pid: int, deadline: float) -> int:
    """Waits for the child until `deadline`, then kills it; always reaps it (no zombies)."""
    pause = 0.0005
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return status
        time.sleep(pause)
        pause = min(pause * 2, 0.002)  # a run's child exits within milliseconds of answering
    os.kill(pid, signal.SIGKILL)
    return os.waitpid(pid, 0)[1]


def _too_slow(seconds: float) -> str:
    """The one message for a run stopped by either time limit: RLIMIT_CPU and the wall-clock deadline
    are the same `seconds`, and which one fires first depends only on how busy the machine is."""
    return f"the model did not finish a sampled run within {seconds:g} s; refused"


def _death(status: int, seconds: float, memory_mb: int) -> str:
    if os.WIFSIGNALED(status):
        number = os.WTERMSIG(status)
        if number == signal.SIGXCPU:
            return _too_slow(seconds)
        if number == signal.SIGKILL:
            return "the system killed the sampled run (SIGKILL, most likely out of memory); refused"
        name = signal.Signals(number).name if number in signal.Signals._value2member_map_ else str(number)
        return f"onnxruntime crashed on the model ({name}); refused"
    code = os.WEXITSTATUS(status)
    if code == _EXIT_MEMORY:
        return f"the model needs more than {memory_mb} MB of memory to load or run; refused"
    return f"the verification process ended with status {code} without an answer; refused"


_EXIT_MEMORY = 3


def _child(model: bytes, feeds: dict, output: str, seconds: float, memory_mb: int, fd: int) -> None:
    import resource

    code = 0
    try:
        # the protocol streams are the helper's: a hostile run must not write into them
        null = os.open(os.devnull, os.O_RDWR)
        os.dup2(null, 0)
        os.dup2(null, 1)
        base = os.sysconf("SC_PAGE_SIZE") * int(Path("/proc/self/statm").read_text().split()[0])
        memory = base + memory_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
        resource.setrlimit(resource.RLIMIT_DATA, (memory, memory))
        cpu = math.ceil(seconds)
        resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
        resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0))
        reply: dict[str, object]
        try:
            out = np.ascontiguousarray(_session_run(model, feeds, output))
            if out.nbytes > MAX_RESULT_BYTES or str(out.dtype) not in _DTYPES:
                reply = {"problem": f"the model returned {out.nbytes} bytes of {out.dtype} on a sampled batch; refused"}
                data = b""
            else:
                reply, data = {"dtype": str(out.dtype), "shape": list(out.shape)}, out.tobytes()
        except MemoryError:
            code = _EXIT_MEMORY
        except Exception as error:  # onnxruntime reports a failed allocation as a plain error
            if "alloc" in str(error).lower() or "bad_alloc" in str(error):
                code = _EXIT_MEMORY
            else:
                reply, data = {"problem": _ort_problem(error)}, b""
        if code == 0:
            _write_frames(fd, json.dumps(reply).encode(), data)
    except MemoryError:
        code = _EXIT_MEMORY
    except BaseException:
        code = 1
    finally:
        os._exit(code)
