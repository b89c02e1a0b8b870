#!/usr/bin/env python3
"""Runs the code blocks of README.md and docs/*.md that are marked runnable, and fails if one fails.

A block is runnable when an HTML comment precedes its fence (invisible on GitHub and on the site):

    <!-- runnable -->                              the block runs as shown
    <!-- runnable: --set control.iterations=1 -->  as shown, with these arguments added to every `darkhole run`,
                                                   `jacobian`, `probes`, `centre` and `simulate-bench` (the reduced
                                                   size that keeps the test suite short)

Shell blocks (sh, bash) run under `bash -euo pipefail` in a scratch folder that links the repository's examples/,
docs/ and python/, with `darkhole` being the program under test; Python blocks run with the module under test on
the path. Usage: run_doc_commands.py ROOT PROGRAM SCRATCH [PYTHONPATH]."""
import os
import pathlib
import re
import shlex
import shutil
import subprocess
import sys

BLOCK = re.compile(r"<!-- runnable(?::\s*(?P<extra>.*?))?\s*-->\s*\n```(?P<lang>\w+)\n(?P<code>.*?)\n```", re.S)


def blocks(root):
    for page in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        text = page.read_text()
        for m in BLOCK.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            yield page.relative_to(root), line, m.group("lang"), m.group("code"), m.group("extra") or ""


def main():
    root, program, scratch = (pathlib.Path(a).resolve() for a in sys.argv[1:4])
    python_path = str(pathlib.Path(sys.argv[4]).resolve()) if len(sys.argv) > 4 else ""
    found = list(blocks(root))
    if not found:
        sys.exit("run_doc_commands: no runnable block found (are the markers gone?)")
    failures = 0
    for n, (page, line, lang, code, extra) in enumerate(found):
        work = scratch / f"block-{n}"
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir(parents=True)
        for name in ("examples", "docs", "python"):
            (work / name).symlink_to(root / name)
        env = dict(os.environ, DARKHOLE_PROGRAM=str(program), PYTHONPATH=python_path)
        if lang in ("sh", "bash"):
            prelude = (f"extra=({' '.join(shlex.quote(a) for a in shlex.split(extra))})\n"
                       'darkhole() { case "$1" in run|jacobian|probes|centre|simulate-bench) "$DARKHOLE_PROGRAM" "$@" "${extra[@]}" ;;\n'
                       '                          *) "$DARKHOLE_PROGRAM" "$@" ;; esac; }\n')
            command = ["bash", "-euo", "pipefail", "-c", prelude + code]
        elif lang == "python":
            if extra:
                sys.exit(f"{page}:{line}: a Python block takes no extra arguments")
            command = [sys.executable, "-c", code]
        else:
            sys.exit(f"{page}:{line}: a runnable block must be sh, bash or python, not {lang}")
        result = subprocess.run(command, cwd=work, env=env, capture_output=True, text=True)
        status = "ok" if result.returncode == 0 else f"FAILED ({result.returncode})"
        print(f"{page}:{line}: {lang} block {status}", flush=True)
        if result.returncode != 0:
            failures += 1
            print(result.stdout[-3000:], result.stderr[-3000:], sep="\n")
    print(f"{len(found) - failures} of {len(found)} runnable blocks succeeded")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
