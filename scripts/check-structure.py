#!/usr/bin/env python3
"""Structure checks over the workspace's Rust sources (issue 32), stdlib only.

(a) No import circles: no file imports a file of the same crate that imports it back. An
    import is a `crate::...` path (in a `use` tree or in code) or a `super::...` path (a
    child using its parent's items counts); it points at the file that holds the longest
    prefix of the path. A parent declaring its children (`mod x;`) and `self::` or bare
    relative paths are not imports. Comments, doc links and strings are skipped.
(b) No .rs file over 600 lines (in-file tests included).
(c) No function over 80 lines, from its `fn` line to its closing brace, outside tests:
    functions in `#[cfg(test)]` items, `#[test]` functions and files named tests.rs, files
    under a tests/ folder or declared under `#[cfg(test)]` are exempt.

Prints every violation and exits 1 if there is any. Run from anywhere:
`python3 scripts/check-structure.py`.
"""

import os
import re
import sys
from collections import defaultdict

MAX_FILE_LINES = 600
MAX_FN_LINES = 80
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SKIP_DIRS = {"target", ".git", "node_modules", ".venv", "venv"}

IDENT_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def tokenize(text):
    """Identifiers, `::` and single punctuation characters as (kind, value, line); comments,
    strings, chars and lifetimes are dropped (a `'a` lifetime yields nothing)."""
    toks = []
    i, n, line = 0, len(text), 1
    while i < n:
        c = text[i]
        if c == "\n":
            line += 1
            i += 1
        elif c.isspace():
            i += 1
        elif text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text.startswith("/*", i):
            depth, i = 1, i + 2
            while i < n and depth:
                if text.startswith("/*", i):
                    depth, i = depth + 1, i + 2
                elif text.startswith("*/", i):
                    depth, i = depth - 1, i + 2
                else:
                    line += text[i] == "\n"
                    i += 1
        elif c in "rb" and re.match(r"(br|r)#*\"", text[i:i + 300]):
            m = re.match(r"(br|r)(#*)\"", text[i:])
            close = '"' + m.group(2)
            j = text.find(close, i + m.end())
            j = n if j < 0 else j + len(close)
            line += text.count("\n", i, j)
            i = j
        elif c == '"' or (c == "b" and text.startswith('b"', i)):
            i += 1 if c == '"' else 2
            while i < n and text[i] != '"':
                if text[i] == "\\":
                    i += 1
                line += text[i] == "\n"
                i += 1
            i += 1
        elif c == "'" or (c == "b" and text.startswith("b'", i)):
            k = i + (1 if c == "'" else 2)
            if k < n and text[k] == "\\":
                j = k + 1
                while j < n and text[j] != "'":
                    j += 1
                i = j + 1
            elif k + 1 < n and text[k + 1] == "'":
                i = k + 2
            else:  # a lifetime or label: skip the quote, the name follows as an ident
                m = IDENT_RE.match(text, k)
                i = m.end() if m else k
        elif c.isalpha() or c == "_":
            m = IDENT_RE.match(text, i)
            toks.append(("id", m.group(), line))
            i = m.end()
        elif c.isdigit():
            m = re.compile(r"[0-9][0-9A-Za-z_]*(\.[0-9][0-9A-Za-z_]*)?").match(text, i)
            toks.append(("num", m.group(), line))
            i = m.end()
        elif text.startswith("::", i):
            toks.append(("p", "::", line))
            i += 2
        else:
            toks.append(("p", c, line))
            i += 1
    return toks


def attr_is_test(toks):
    """`#[cfg(test)]` or `#[test]` (the tokens between the brackets)."""
    vals = [t[1] for t in toks]
    return vals == ["test"] or vals == ["cfg", "(", "test", ")"]


def parse_use_tree(toks, i, prefix, out, line):
    """Expands a `use` tree starting at toks[i] into full paths; returns the index after it."""
    path = list(prefix)
    while i < len(toks):
        kind, val, ln = toks[i]
        if val == "{":
            i += 1
            while i < len(toks) and toks[i][1] != "}":
                i = parse_use_tree(toks, i, path, out, ln)
                if i < len(toks) and toks[i][1] == ",":
                    i += 1
            out.append((path, line))
            return i + 1
        if kind == "id" and val == "as":
            i += 2
            continue
        if kind == "id" or val == "*":
            path.append(val)
            i += 1
            if i < len(toks) and toks[i][1] == "::":
                i += 1
                continue
        out.append((path, line))
        return i
    return i


class FileScan:
    """What one file holds: its import paths (each with the inline module path it is in),
    its functions and the child modules it declares under #[cfg(test)]."""

    def __init__(self, text):
        self.lines = text.count("\n") + (0 if text.endswith("\n") or not text else 1)
        self.imports = []  # (path segments, inline module stack, line)
        self.functions = []  # (name, first line, last line, exempt)
        self.test_mods = set()
        self.child_mods = set()
        self.file_is_test = False
        self._scan(tokenize(text))

    def _scan(self, toks):
        # Each open brace: (kind, name, is_test); kind is "mod", "fn" or "block".
        stack = []
        pending_test = False
        pending_item = None  # ("mod", name) or ("fn", name, line) waiting for its `{`
        i, n = 0, len(toks)

        def in_test():
            return self.file_is_test or any(s[2] for s in stack)

        def mods():
            return [s[1] for s in stack if s[0] == "mod"]

        while i < n:
            kind, val, line = toks[i]
            if val == "#" and i + 1 < n and toks[i + 1][1] in ("[", "!"):
                inner = toks[i + 1][1] == "!"
                j = i + (3 if inner else 2)
                depth, start = 1, j
                while j < n and depth:
                    depth += {"[": 1, "]": -1}.get(toks[j][1], 0)
                    j += 1
                if attr_is_test(toks[start:j - 1]):
                    if inner and not stack:
                        self.file_is_test = True
                    else:
                        pending_test = True
                i = j
                continue
            if kind == "id" and val == "use" and (i == 0 or toks[i - 1][1] != "::"):
                out = []
                j = parse_use_tree(toks, i + 1, [], out, line)
                for path, ln in out:
                    if path and path[0] in ("crate", "super"):
                        self.imports.append((path, mods(), ln))
                i = j
                continue
            if kind == "id" and val in ("crate", "super") and i + 1 < n and toks[i + 1][1] == "::":
                if i > 0 and toks[i - 1][1] in ("::", "$"):
                    i += 1
                    continue
                path, j = [val], i + 2
                while j < n and toks[j][0] == "id":
                    path.append(toks[j][1])
                    if j + 1 < n and toks[j + 1][1] == "::":
                        j += 2
                    else:
                        j += 1
                        break
                self.imports.append((path, mods(), line))
                i = j
                continue
            if kind == "id" and val == "mod" and i + 1 < n and toks[i + 1][0] == "id":
                name = toks[i + 1][1]
                if i + 2 < n and toks[i + 2][1] == ";":
                    if not stack:
                        self.child_mods.add(name)
                    if pending_test or in_test():
                        self.test_mods.add(name)
                    pending_test = False
                    i += 3
                    continue
                pending_item = ("mod", name)
                i += 2
                continue
            if kind == "id" and val == "fn" and i + 1 < n and toks[i + 1][0] == "id":
                pending_item = ("fn", toks[i + 1][1], line)
                # A body-less declaration ends at `;` before any `{` at depth 0.
                j, depth = i + 2, 0
                while j < n:
                    v = toks[j][1]
                    if v in ("(", "["):
                        depth += 1
                    elif v in (")", "]"):
                        depth -= 1
                    elif v == "{" and depth == 0:
                        break
                    elif v == ";" and depth == 0:
                        pending_item = None
                        pending_test = False
                        break
                    j += 1
                i = j if pending_item is None else i + 2
                continue
            if val == "{":
                is_test = pending_test
                if pending_item and pending_item[0] == "mod":
                    stack.append(("mod", pending_item[1], is_test))
                elif pending_item and pending_item[0] == "fn":
                    exempt = is_test or in_test()
                    stack.append(("fn", (pending_item[1], pending_item[2], exempt), is_test))
                else:
                    stack.append(("block", None, is_test))
                pending_item, pending_test = None, False
                i += 1
                continue
            if val == "}":
                if stack:
                    top = stack.pop()
                    if top[0] == "fn":
                        name, first, exempt = top[1]
                        self.functions.append((name, first, line, exempt))
                i += 1
                continue
            if val == ";":
                pending_item, pending_test = None, False
            i += 1


def find_crates():
    """Every member crate: a folder below the root with a Cargo.toml."""
    crates = []
    for dirpath, dirnames, filenames in os.walk(ROOT):
        dirnames[:] = sorted(d for d in dirnames if d not in SKIP_DIRS and not d.startswith("."))
        if dirpath != ROOT and "Cargo.toml" in filenames:
            crates.append(dirpath)
    return crates


def rust_files(base):
    out = []
    for dirpath, dirnames, filenames in os.walk(base):
        dirnames[:] = sorted(d for d in dirnames if d not in SKIP_DIRS and not d.startswith("."))
        for f in sorted(filenames):
            if f.endswith(".rs"):
                out.append(os.path.join(dirpath, f))
    return out


def module_key(crate, path):
    """(tree, module path) of a file, or None for a file outside a module tree (build.rs).
    The tree is "src" for the library and main binary, "src/bin/NAME" for another binary,
    and "tests", "benches" or "examples" for those folders' shared children; an
    integration test, bench or example file is a root of its own ("tests/cli.rs", ())."""
    rel = os.path.relpath(path, crate).split(os.sep)
    top, parts = rel[0], rel[1:]
    if top not in ("src", "tests", "benches", "examples") or not parts:
        return None
    if top == "src" and parts[0] == "bin" and len(parts) > 1:
        name = os.path.splitext(parts[1])[0]
        top, parts = "src/bin/" + name, parts[2:] or ["main.rs"]
    elif top != "src" and len(parts) == 1:
        return (top + "/" + parts[0], ())
    stem = os.path.splitext(parts[-1])[0]
    mod = parts[:-1] + ([] if stem in ("mod", "lib", "main") else [stem])
    return (top, tuple(mod))


def crate_circles(crate, scans):
    """(a) for one crate: every pair of files that import each other."""
    keys = {p: module_key(crate, p) for p in scans}
    by_key = defaultdict(list)
    for p, k in keys.items():
        if k is not None:
            by_key[k].append(p)

    def root_of(tree, top):
        """The root file of a module tree that declares its top-level module `top`."""
        roots = by_key.get((tree, ()), [])
        for r in roots:
            if top is None or top in scans[r].child_mods:
                return r
        return roots[0] if len(roots) == 1 else None

    def resolve(src, path, inline):
        tree, mod = keys[src]
        if tree.startswith(("tests/", "benches/", "examples/")):
            tree_of_children = tree.split("/")[0]
        else:
            tree_of_children = tree
        if path[0] == "crate":
            full = list(path[1:])
        else:
            cur, segs = list(mod) + list(inline), list(path)
            while segs and segs[0] == "super":
                if not cur:
                    return None
                cur.pop()
                segs = segs[1:]
            if len(cur) >= len(mod):
                return None  # the parent of an inline module: this same file
            full = cur + segs
        for cut in range(len(full), 0, -1):
            cand = by_key.get((tree_of_children, tuple(full[:cut])))
            if cand:
                return cand[0]
        if mod == () and tree != tree_of_children:
            return src  # an integration test's own root
        if tree_of_children != tree:
            return None  # `crate::` from a shared child: its root is whichever test includes it
        return root_of(tree, mod[0] if mod else None) if mod else src

    edges = defaultdict(list)  # (src, dst) -> [(line, path)]
    for p, s in scans.items():
        if keys[p] is None:
            continue
        for path, inline, line in s.imports:
            dst = resolve(p, path, inline)
            if dst and dst != p:
                edges[(p, dst)].append((line, "::".join(path)))
    out = []
    for (a, b), where in sorted(edges.items()):
        if a < b and (b, a) in edges:
            back = edges[(b, a)]
            ra, rb = os.path.relpath(a, ROOT), os.path.relpath(b, ROOT)

            def more(w):
                return f" (+{len(w) - 1} more)" if len(w) > 1 else ""

            out.append(
                f"  {ra} <-> {rb}: line {where[0][0]} {where[0][1]}{more(where)}; "
                f"line {back[0][0]} {back[0][1]}{more(back)}"
            )
    return out


def crate_sizes(crate, scans):
    """(b) and (c) for one crate."""
    keys = {p: module_key(crate, p) for p in scans}
    by_key = {k: p for p, k in keys.items() if k is not None}
    test_files = set()
    for p, s in scans.items():
        if keys[p] is None:
            continue
        tree, mod = keys[p]
        tree = tree.split("/")[0] if tree.startswith(("tests/", "benches/", "examples/")) else tree
        for m in s.test_mods:
            child = by_key.get((tree, mod + (m,)))
            if child:
                test_files.add(child)
    big, long_fns = [], []
    for p, s in scans.items():
        rel = os.path.relpath(p, ROOT)
        if s.lines > MAX_FILE_LINES:
            big.append((rel, s.lines))
        parts = os.path.relpath(p, crate).split(os.sep)
        exempt_file = (
            s.file_is_test
            or parts[-1] == "tests.rs"
            or "tests" in parts[:-1]
            or p in test_files
        )
        for name, first, last, exempt in s.functions:
            length = last - first + 1
            if length > MAX_FN_LINES and not exempt and not exempt_file:
                long_fns.append((rel, first, name, length))
    return big, long_fns


def main():
    circles, big, long_fns = {}, [], []
    for crate in find_crates():
        scans = {}
        for p in rust_files(crate):
            with open(p, encoding="utf-8") as fh:
                scans[p] = FileScan(fh.read())
        c = crate_circles(crate, scans)
        if c:
            circles[os.path.relpath(crate, ROOT)] = c
        b, f = crate_sizes(crate, scans)
        big += b
        long_fns += f

    count = 0
    if circles:
        print("(a) import circles (a file importing a file that imports it back):")
        for crate_rel in sorted(circles):
            print(f" {crate_rel}/:")
            for line in circles[crate_rel]:
                print(line)
                count += 1
    if big:
        print(f"(b) files over {MAX_FILE_LINES} lines:")
        for rel, n in sorted(big):
            print(f"  {rel}: {n} lines")
            count += 1
    if long_fns:
        print(f"(c) functions over {MAX_FN_LINES} lines (outside tests):")
        for rel, first, name, length in sorted(long_fns):
            print(f"  {rel}:{first} fn {name}: {length} lines")
            count += 1
    if count:
        print(f"{count} structure violation(s)")
        return 1
    print(f"structure: no import circles, no file over {MAX_FILE_LINES} lines, "
          f"no function over {MAX_FN_LINES} lines")
    return 0


if __name__ == "__main__":
    sys.exit(main())
