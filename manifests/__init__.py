"""The shared data model of agentpkg: manifests, ports, stack files, identifiers, problems and their checks.

The model is pure: it parses what it is given and reads a file only where it is asked to parse
one (`load_manifest`, `toml_safe.load_toml_file`); it writes nothing, starts no process and opens
no connection. Package I/O sits beside it in `manifests/package_io/` (archives, atomic writes, the
sandbox and its helper processes), and `verify` and `onnx_policy` use it to check a package's
policy. Other parts (registry_server, client, runtime) import all of this; it imports none of them.
"""
