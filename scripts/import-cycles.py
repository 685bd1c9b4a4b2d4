#!/usr/bin/env python3
"""Import cycles between a crate's top-level modules.

Usage: scripts/import-cycles.py [--with-tests] [CRATE_SRC]   (default: gateway/src)

Reads every .rs file under CRATE_SRC, takes each file's top-level module
(`master/cycle.rs` -> `master`, `config.rs` -> `config`), and every
`crate::NAME` path in it (in `use` lines and in code), and prints the
import graph's strongly connected components of more than one module, i.e.
the cycles, with the files that make each edge, and the pairs of modules
that import each other. Exit status 1 when there is a cycle. Comments and
doc comments are ignored; so is test code (a `#[cfg(test)]` module to the
end of its file, a file declared `#[cfg(test)] mod NAME;`) unless
--with-tests is given.
"""
import os
import re
import sys


def module_of(root, path):
    rel = os.path.relpath(path, root)
    first = rel.split(os.sep)[0]
    return first[:-3] if first.endswith(".rs") else first


def strip_comments(text):
    out = []
    for line in text.splitlines():
        i = line.find("//")
        out.append(line if i < 0 else line[:i])
    return "\n".join(out)


TEST_MOD = re.compile(r"^#\[cfg\(test\)\]\s*\n\s*(?:pub(?:\([a-z]+\))? )?mod (\w+);", re.M)
TEST_BLOCK = re.compile(r"^#\[cfg\(test\)\]\s*\n\s*mod \w+ \{", re.M)


def test_files(root):
    """Files of modules declared `#[cfg(test)] mod NAME;`."""
    out = set()
    for d, _, files in os.walk(root):
        for f in files:
            if not f.endswith(".rs"):
                continue
            p = os.path.join(d, f)
            base = d if f in ("mod.rs", "lib.rs", "main.rs") else os.path.join(d, f[:-3])
            for name in TEST_MOD.findall(open(p, encoding="utf-8").read()):
                out.add(os.path.normpath(os.path.join(base, name + ".rs")))
                out.add(os.path.normpath(os.path.join(base, name, "mod.rs")))
    return out


def graph(root, with_tests):
    edges = {}
    skip = set() if with_tests else test_files(root)
    for d, _, files in os.walk(root):
        for f in files:
            if not f.endswith(".rs"):
                continue
            p = os.path.join(d, f)
            m = module_of(root, p)
            if m in ("lib", "main") or os.path.normpath(p) in skip:
                continue
            text = open(p, encoding="utf-8").read()
            if not with_tests:
                t = TEST_BLOCK.search(text)
                if t:
                    text = text[: t.start()]
            text = strip_comments(text)
            for t in re.findall(r"\bcrate::([a-z_][a-z0-9_]*)", text):
                if t != m:
                    edges.setdefault(m, {}).setdefault(t, set()).add(os.path.relpath(p, root))
            edges.setdefault(m, {})
    return edges


def sccs(edges):
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, {}):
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
            out.append(sorted(comp))

    for v in list(edges):
        if v not in index:
            visit(v)
    return out


def main():
    args = [a for a in sys.argv[1:] if a != "--with-tests"]
    with_tests = len(args) != len(sys.argv) - 1
    root = args[0] if args else "gateway/src"
    edges = graph(root, with_tests)
    cycles = [c for c in sccs(edges) if len(c) > 1]
    print(f"{root}: {len(edges)} top-level modules, {sum(len(v) for v in edges.values())} import edges")
    for c in cycles:
        print(f"cycle: {' <-> '.join(c)}")
        for a in c:
            for b in c:
                if b in edges.get(a, {}):
                    files = ", ".join(sorted(edges[a][b]))
                    print(f"  {a} -> {b}: {files}")
    mutual = sorted(
        (a, b) for a in edges for b in edges[a] if a < b and a in edges.get(b, {})
    )
    for a, b in mutual:
        print(f"mutual: {a} <-> {b}")
    print(f"{len(cycles)} import cycle(s), {len(mutual)} pair(s) of modules importing each other"
          + ("" if with_tests else " (test code not counted)"))
    return 1 if cycles else 0


if __name__ == "__main__":
    sys.exit(main())
