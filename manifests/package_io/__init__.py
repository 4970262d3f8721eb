"""Package I/O beside the data model: archives, atomic file writes, the sandbox and helper processes.

- `archive`        reading an `.agent` archive (bounded, every member checked) and its digest;
- `archive_stream` packing and unpacking member by member, so memory does not grow with a package;
- `files`          writing a file whole or not at all (temp file, fsync, rename);
- `sandbox`        running an untrusted ONNX model in a child process under time and memory limits;
- `helper_pool`    the pool of helper processes the sandbox and the registry's verifiers share.

The rest of `agentpkg.manifests` is the data model, which reads a file only where it is asked to
parse one (`load_manifest`, `toml_safe.load_toml_file`); the model imports from here only inside
the functions that write (`manifest.dump_manifest`).
"""

ARCHIVE_SUFFIX = ".agent"  # a packed agent's file name ends so; here, so that telling a path needs no archive code
