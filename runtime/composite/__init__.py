"""Composites at run time: a stack package packed from a stack file (`pack`) and expanded back into
its nodes inside an embedding stack (`expand`), with every wire across the boundary checked.

The data model (the `[package]` and `[[expose]]` tables, `composite.toml`, the verification of a
stack package) is `manifests/composite.py`; installing a composite with everything it pins is
`client/dependencies.py`. docs/composites.md is the user's guide.
"""
