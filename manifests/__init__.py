"""The shared data model of agentpkg: manifests, ports, stack files, archives and their checks.

Everything here is pure (no files, no network): other parts (registry_server, client, runtime)
import it; it imports none of them.
"""
