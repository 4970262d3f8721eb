"""A URDF's joints as one bounded tree: the checks every walk over them relies on.

FK, the chain checks and PyBullet all walk a URDF from link to parent link. A file whose joints
form a cycle sent that walk round for ever (memory growing without bound), so before anything
walks, a URDF must be one tree within these bounds:

| what | bound |
|---|---|
| links / joints | 256 each |
| depth (joints from the root link to any link) | 64 |

and every joint has a unique name and a declared parent and child link (not the same one); no
link has two parent joints or is its own ancestor (a cycle, refused naming its joints in order);
there is exactly one root link. Every problem is listed at once; each walk here visits a link at
most once, so the checks themselves are linear in the file.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from agentpkg.manifests.identifiers import show
from agentpkg.manifests.problems import Problem, Where

URDF = Where(field=("urdf",), label="urdf")  # the robot file's `urdf` field: where a URDF's problems are

LINKS_MAX = 256
JOINTS_MAX = 256
DEPTH_MAX = 64
SHOWN_MAX = 20  # joints named in one cycle message


@dataclass(frozen=True)
class Edge:
    """One joint as the tree sees it: "" for a name or link the file does not give."""

    name: str
    parent: str
    child: str


def size_problems(file: str, links: int, joints: int) -> list[Problem]:
    """The counts alone: checked before anything is built per joint."""
    return [f"urdf: {show(file)} has {n} {what}, over the limit of {limit}"
            for what, n, limit in (("links", links, LINKS_MAX), ("joints", joints, JOINTS_MAX)) if n > limit]


def tree_problems(file: str, joints: list[Edge], links: list[str]) -> list[Problem]:
    """Everything that keeps `joints` over `links` (both in file order) from being one bounded tree."""
    counts = size_problems(file, len(links), len(joints))
    if counts:
        return counts
    problems = _duplicates("link", links) + _duplicates("joint", [j.name for j in joints if j.name])
    declared = set(links)
    parents: dict[str, list[Edge]] = {}
    for i, joint in enumerate(joints):
        if not joint.name:
            problems.append(Problem(URDF, f"a joint without a name (joint {i + 1} in the file): give every joint a unique name"))
            continue
        ends = [(end, getattr(joint, end)) for end in ("parent", "child")]
        for end, value in ends:
            if not value:
                problems.append(Problem(URDF, f"joint '{show(joint.name)}' has no <{end} link=\"...\"/>: give it one"))
            elif value not in declared:
                problems.append(Problem(URDF, f"joint '{show(joint.name)}' names {end} link '{show(value)}', which the URDF "
                                "does not declare: add that <link> or fix the name"))
        if joint.parent and joint.parent == joint.child:
            problems.append(Problem(URDF, f"joint '{show(joint.name)}' has link '{show(joint.child)}' as both parent and "
                            "child: a joint connects two links"))
        elif joint.child:
            parents.setdefault(joint.child, []).append(joint)
    for child, edges in parents.items():
        if len(edges) > 1:
            problems.append(Problem(URDF, f"link '{show(child)}' has {len(edges)} parent joints "
                            f"({', '.join(show(e.name) for e in edges[:8])}): a link hangs from one joint only; "
                            "remove the others or give them their own child links"))
    parent_of = {child: edges[0] for child, edges in parents.items()}
    problems += _cycles(parent_of, links)
    if problems:
        return problems  # roots and depth mean nothing in a graph that is not a tree
    roots = [link for link in links if link not in parent_of]
    if len(roots) != 1:
        named = ", ".join(show(r) for r in roots[:8]) + (", ..." if len(roots) > 8 else "")
        return [f"urdf: {len(roots)} root links ({named}): a URDF is one tree; attach every link to the chain "
                "with a joint, or remove the ones that hang free"] if roots else ["urdf: the URDF declares no links"]
    return _depth_problems(parent_of, links, roots[0])


def _duplicates(what: str, names: list[str]) -> list[Problem]:
    return [f"urdf: {what} name '{show(name)}' is used {count} times: {what} names must be unique"
            for name, count in Counter(names).items() if count > 1 and name][:8]


def _cycles(parent_of: dict[str, Edge], links: list[str]) -> list[Problem]:
    """Each cycle of parent links once, its joints named in order from parent to child."""
    problems, state = [], {}  # link -> "walking" (on the current walk up) or "done"
    for start in links:
        path, link = [], start
        while link in parent_of and link not in state:  # each link is walked once in all: linear, bounded
            state[link] = "walking"
            path.append(link)
            link = parent_of[link].parent
        if state.get(link) == "walking":
            ring = path[path.index(link):]
            names = [show(parent_of[ring_link].name) for ring_link in reversed(ring)]
            shown = " -> ".join(names[:SHOWN_MAX]) + (f" -> ... ({len(names)} joints)" if len(names) > SHOWN_MAX else "")
            problems.append(Problem(URDF, f"the joints {shown} form a cycle (link {show(link)} is its own ancestor): a URDF "
                            "is a tree; remove one of these joints or give it another child link"))
        for walked in path:
            state[walked] = "done"
    return problems


def _depth_problems(parent_of: dict[str, Edge], links: list[str], root: str) -> list[Problem]:
    depth: dict[str, int] = {root: 0}
    for start in links:  # no cycles by now: each walk up stops at a link whose depth is known
        path, link = [], start
        while link not in depth:
            path.append(link)
            link = parent_of[link].parent
        for walked in reversed(path):
            depth[walked] = depth[link] + 1
            link = walked
    deepest = max(links, key=lambda name: depth[name])
    if depth[deepest] <= DEPTH_MAX:
        return []
    return [f"urdf: the chain from {show(root)} to {show(deepest)} is {depth[deepest]} joints deep, over the limit "
            f"of {DEPTH_MAX}"]
