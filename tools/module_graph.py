#!/usr/bin/env python3
"""The module graph of each crate of the workspace, and its cycles.

    tools/module_graph.py            # exit 1 and list them if any crate has an import cycle
    tools/module_graph.py --edges    # also print every crate's edges

A module is a file (`foo.rs`, `foo/mod.rs`) or an inline `mod name { .. }`
block. An edge `a -> b` means code in `a` names something in `b` through
`crate::`, `super::` or `self::` paths (in `use` declarations or in
expressions). A `mod` declaration is not an edge, nor is a module's use of
its own descendants' items by plain relative paths; `#[cfg(test)]` modules
are left out (tests may reach anywhere). A cycle is a strongly connected
set of two or more modules. Standard library only.
"""

import re
import argparse
import sys
from pathlib import Path

CRATES = {
    "cadet-core": "shared/src",
    "cadet-report": "shared/report/src",
    "cadet-api": "shared/api/src",
    "cadet-server": "backend/src",
    "cadet-workbench": "frontend/src",
}

PATH = re.compile(r"\b(crate|super|self)((?:::[A-Za-z_][A-Za-z0-9_]*)+)")
USE = re.compile(r"\buse\s+((?:crate|super|self)\b[^;]*);", re.S)
INLINE_MOD = re.compile(r"^\s*(?:pub(?:\([^)]*\))?\s+)?mod\s+([A-Za-z_][A-Za-z0-9_]*)\s*\{", re.M)


def strip_comments(text):
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    return "\n".join(re.sub(r"//.*$", "", line) for line in text.splitlines())


def strip_strings(text):
    return re.sub(r'"(?:\\.|[^"\\])*"', '""', text)


def module_files(src):
    """module path (tuple) -> file, for every file of the crate."""
    mods = {}
    for f in sorted(src.rglob("*.rs")):
        rel = f.relative_to(src)
        parts = list(rel.with_suffix("").parts)
        if rel.parts[0] == "bin":
            continue  # binaries are crates of their own
        if parts[-1] == "mod":
            parts = parts[:-1]
        if parts in (["lib"], ["main"]):
            parts = []
        mods[tuple(parts)] = f
    return mods


def split_inline(module, text):
    """The file's own code and its inline (non-test) modules' code, by module."""
    out = {module: ""}
    pos = 0
    for m in INLINE_MOD.finditer(text):
        if m.start() < pos:
            continue
        start = m.end()
        depth, i = 1, start
        while i < len(text) and depth:
            depth += {"{": 1, "}": -1}.get(text[i], 0)
            i += 1
        before = text[max(0, m.start() - 40) : m.start()]
        out[module] += text[pos : m.start()]
        if "cfg(test)" not in before:
            out.update(split_inline(module + (m.group(1),), text[start : i - 1]))
        pos = i
    out[module] += text[pos:]
    return out


def expand_use(tree):
    """`crate::{a::B, c::{d, e}}` -> ["crate::a::B", "crate::c::d", "crate::c::e"]."""
    tree = re.sub(r"\s+", "", tree)
    if "{" not in tree:
        return [tree]
    head, rest = tree.split("{", 1)
    body = rest[: rest.rfind("}")]
    items, depth, cur = [], 0, ""
    for ch in body:
        if ch == "," and depth == 0:
            items.append(cur)
            cur = ""
            continue
        depth += {"{": 1, "}": -1}.get(ch, 0)
        cur += ch
    items.append(cur)
    out = []
    for item in filter(None, items):
        out += expand_use(head + item)
    return out


def resolve(module, path, modules):
    """The module a `crate::`/`super::`/`self::` path names (deepest existing prefix)."""
    segments = path.split("::")
    if segments[0] == "crate":
        base, rest = (), segments[1:]
    else:
        base = module
        while segments and segments[0] in ("super", "self"):
            if segments.pop(0) == "super":
                base = base[:-1]
        rest = segments
    target = base
    for seg in rest:
        if base + (seg,) in modules or target + (seg,) in modules:
            target = target + (seg,)
        else:
            break
    return target


def graph(src):
    files = module_files(src)
    code = {}
    for module, f in files.items():
        text = strip_strings(strip_comments(f.read_text()))
        code.update(split_inline(module, text))
    modules = set(code)
    edges = {m: set() for m in modules}
    for module, text in code.items():
        paths = [p for tree in USE.findall(text) for p in expand_use(tree)]
        paths += [m.group(1) + m.group(2) for m in PATH.finditer(USE.sub("", text))]
        for p in paths:
            target = resolve(module, p, modules)
            # Naming one's own descendant (or oneself) is structure, not an import.
            if target != module and target[: len(module)] != module:
                edges[module].add(target)
    return edges


def cycles(edges):
    """Strongly connected components of two or more modules (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def name(module):
    return "::".join(module) or "(root)"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--edges", action="store_true", help="also print every crate's edges (module -> module it uses)")
    show = parser.parse_args().edges
    found = 0
    for crate, src in CRATES.items():
        src = Path(src)
        if not src.is_dir():
            continue
        edges = graph(src)
        comps = cycles(edges)
        n_edges = sum(len(v) for v in edges.values())
        print(f"{crate}: {len(edges)} modules, {n_edges} edges, {len(comps)} cycle(s)")
        if show:
            for m in sorted(edges):
                for t in sorted(edges[m]):
                    print(f"  {name(m)} -> {name(t)}")
        for comp in comps:
            found += 1
            members = set(comp)
            print("  cycle: " + " <-> ".join(name(m) for m in comp))
            for m in comp:
                for t in sorted(edges[m] & members):
                    print(f"    {name(m)} -> {name(t)}")
    sys.exit(1 if found else 0)


if __name__ == "__main__":
    main()
