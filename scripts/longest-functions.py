#!/usr/bin/env python3
"""The longest functions of a Rust source tree, by lines.

Usage: scripts/longest-functions.py [SRC] [N]   (default: gateway/src 10)

A function runs from its `fn` line to the line of its closing brace,
found by counting braces outside strings, chars and comments (good enough
for rustfmt-formatted code). Test modules are included; the path and the
start line name each function.
"""
import os
import re
import sys

FN = re.compile(r"^\s*(?:pub(?:\([^)]*\))?\s+)?(?:const\s+)?(?:async\s+)?(?:unsafe\s+)?fn\s+(\w+)")


def braces(line):
    """Net brace count of a line, ignoring strings, chars and // comments."""
    n, i, s = 0, 0, line
    while i < len(s):
        c = s[i]
        if s.startswith("//", i):
            break
        if c == '"':
            i += 1
            while i < len(s) and s[i] != '"':
                i += 2 if s[i] == "\\" else 1
        elif c == "'" and i + 2 < len(s) and (s[i + 2] == "'" or s[i + 1] == "\\"):
            j = s.find("'", i + 2)
            i = j if j > 0 else i
        elif c == "{":
            n += 1
        elif c == "}":
            n -= 1
        i += 1
    return n


def functions(path):
    lines = open(path, encoding="utf-8").read().splitlines()
    out = []
    for k, line in enumerate(lines):
        m = FN.match(line)
        if not m:
            continue
        depth, opened = 0, False
        for j in range(k, len(lines)):
            b = braces(lines[j])
            if "{" in lines[j].split("//")[0]:
                opened = True
            depth += b
            if opened and depth <= 0:
                out.append((j - k + 1, path, k + 1, m.group(1)))
                break
            if not opened and lines[j].rstrip().endswith(";"):
                break
    return out


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else "gateway/src"
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 10
    found = []
    for d, _, files in os.walk(root):
        for f in files:
            if f.endswith(".rs"):
                found += functions(os.path.join(d, f))
    found.sort(reverse=True)
    for lines, path, line, name in found[:n]:
        print(f"{lines:5} {os.path.relpath(path, root)}:{line} {name}")


if __name__ == "__main__":
    main()
