#!/usr/bin/env python3
"""Docs that cannot rot: every path a tracked markdown file names must exist.

Checks, in every git-tracked ``*.md`` file (or the files given as arguments):

* every relative markdown link or image target, ``[text](target)`` and ``[id]: target``,
  resolved against the file's own folder (``http:``, ``https:``, ``mailto:`` and other
  schemes, and pure ``#anchor`` links are skipped; a ``#anchor`` or ``?query`` is cut);
* every backticked token that looks like a repository path: it contains a ``/`` and starts
  with a top-level entry of the repository (``server/``, ``web/``, ``assets/``, ``policies/``,
  ``tests/``, ``tools/``, ``docs/``, ``results/``, ``deploy/``, ``benches/``, ``.ci/``), or it
  is ``README.md``, ``CHANGELOG.md`` or ``Cargo.toml``; resolved against the repository root.
  A trailing ``:line``, ``::item`` or ``#anchor`` is cut; tokens holding ``*``, ``<``, ``{``,
  ``$`` or a space are skipped (globs, placeholders, commands).

Fenced code blocks are not read. Prints ``FILE:LINE: PATH`` for each broken path and exits 1;
otherwise prints how many paths it checked and exits 0. Python 3 standard library only.

    python3 tools/check-doc-paths.py                 # every tracked markdown file
    python3 tools/check-doc-paths.py README.md docs/guide/ui.md
"""

import os
import re
import subprocess
import sys
from urllib.parse import unquote

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

PREFIXES = (
    "server/", "web/", "assets/", "policies/", "tests/", "tools/", "docs/",
    "results/", "deploy/", "benches/", ".ci/",
)
ROOT_FILES = ("README.md", "CHANGELOG.md", "Cargo.toml")
SKIP_CHARS = ("*", "<", "{", "$", " ")

FENCE = re.compile(r"^ {0,3}(`{3,}|~{3,})")
INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*(<[^>]*>|[^\s()]+(?:\([^\s()]*\)[^\s()]*)*)(?:\s+(?:\"[^\"]*\"|'[^']*'|\([^)]*\)))?\s*\)")
REFERENCE_DEF = re.compile(r"^ {0,3}\[[^\]]+\]:\s*(<[^>]*>|\S+)")
SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


def tracked_markdown():
    out = subprocess.run(
        ["git", "ls-files", "-z", "*.md"], cwd=ROOT, check=True, capture_output=True
    ).stdout.decode()
    return [p for p in out.split("\0") if p]


def strip_fences(lines):
    """The lines with fenced code blocks blanked (line numbers kept)."""
    kept, fence = [], None
    for line in lines:
        m = FENCE.match(line)
        if fence is None:
            if m:
                fence = m.group(1)
                kept.append("")
                continue
            kept.append(line)
        else:
            if m and m.group(1)[0] == fence[0] and len(m.group(1)) >= len(fence) \
                    and line.strip() == m.group(1):
                fence = None
            kept.append("")
    return kept


def blocks(lines):
    """(first line number, text) of each run of non-blank lines."""
    start, chunk = None, []
    for number, line in enumerate(lines, 1):
        if line.strip():
            if start is None:
                start = number
            chunk.append(line)
        elif chunk:
            yield start, "\n".join(chunk)
            start, chunk = None, []
    if chunk:
        yield start, "\n".join(chunk)


def code_spans(text):
    """(offset, content) of each inline code span, and the text with the spans blanked."""
    spans, blanked, i = [], list(text), 0
    while i < len(text):
        if text[i] == "\\" and i + 1 < len(text) and text[i + 1] == "`":
            i += 2
            continue
        if text[i] != "`":
            i += 1
            continue
        j = i
        while j < len(text) and text[j] == "`":
            j += 1
        run = j - i
        k = j
        close = -1
        while k < len(text):
            if text[k] == "`":
                m = k
                while m < len(text) and text[m] == "`":
                    m += 1
                if m - k == run:
                    close = k
                    break
                k = m
            else:
                k += 1
        if close < 0:
            i = j
            continue
        content = text[j:close].replace("\n", " ")
        if content.startswith(" ") and content.endswith(" ") and content.strip():
            content = content[1:-1]
        spans.append((i, content))
        for p in range(i, close + run):
            if blanked[p] != "\n":
                blanked[p] = " "
        i = close + run
    return spans, "".join(blanked)


def repository_path(token):
    """The path a backticked token names, or None when it names none."""
    if any(c in token for c in SKIP_CHARS):
        return None
    token = token.split("#", 1)[0]
    token = token.split(":", 1)[0]
    if not token:
        return None
    if token in ROOT_FILES:
        return token
    if "/" in token and token.startswith(PREFIXES):
        return token
    return None


def link_path(target, md_file):
    """The repository-relative path a link target names, or None for external or anchor links."""
    target = target.strip()
    if target.startswith("<") and target.endswith(">"):
        target = target[1:-1].strip()
    if not target or target.startswith("#") or SCHEME.match(target):
        return None
    target = target.split("#", 1)[0].split("?", 1)[0]
    if not target:
        return None
    target = unquote(target)
    if target.startswith("/"):
        return target.lstrip("/")
    return os.path.normpath(os.path.join(os.path.dirname(md_file), target))


def exists(path):
    return os.path.exists(os.path.join(ROOT, path))


def check(md_file):
    """(checked, [(line, path)]) for one markdown file, path relative to the repository."""
    with open(os.path.join(ROOT, md_file), encoding="utf-8") as f:
        lines = strip_fences(f.read().splitlines())
    checked, broken = 0, []
    for start, text in blocks(lines):
        spans, prose = code_spans(text)
        for offset, content in spans:
            path = repository_path(content.strip())
            if path is None:
                continue
            checked += 1
            if not exists(path):
                broken.append((start + text.count("\n", 0, offset), content.strip()))
        for m in INLINE_LINK.finditer(prose):
            path = link_path(m.group(1), md_file)
            if path is None:
                continue
            checked += 1
            if not exists(path):
                broken.append((start + prose.count("\n", 0, m.start()), m.group(1)))
        # Reference definitions open a block (they cannot interrupt a paragraph) and may follow
        # one another: "[12.2, 14.9]: the ..." inside a paragraph is prose, not a definition.
        for number, line in enumerate(prose.split("\n")):
            m = REFERENCE_DEF.match(line)
            if not m:
                break
            path = link_path(m.group(1), md_file)
            if path is not None:
                checked += 1
                if not exists(path):
                    broken.append((start + number, m.group(1)))
    return checked, broken


def as_repository_path(arg):
    here = os.path.abspath(arg)
    if os.path.exists(here):
        return os.path.relpath(here, ROOT)
    return arg


def main(argv):
    files = [as_repository_path(a) for a in argv] if argv else tracked_markdown()
    total, failures = 0, 0
    for md_file in files:
        if not os.path.isfile(os.path.join(ROOT, md_file)):
            print(f"{md_file}:0: {md_file} (no such markdown file)")
            failures += 1
            continue
        checked, broken = check(md_file)
        total += checked
        for line, path in broken:
            print(f"{md_file}:{line}: {path}")
        failures += len(broken)
    sys.stdout.flush()
    if failures:
        print(f"{failures} broken path(s) of {total} checked in {len(files)} file(s)", file=sys.stderr)
        return 1
    print(f"{total} paths checked in {len(files)} markdown file(s): all exist")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
