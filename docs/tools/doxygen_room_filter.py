#!/usr/bin/env python3
"""Doxygen input filter: puts every declaration of include/darkhole/<room>/<file>.hpp into the group <room>, so that
the reference has one page per room (docs/api/<room>.md, `doxygengroup`) as the folders have it, without grouping
commands in the headers. Doxygen groups a namespace's members only when the group opens inside the namespace, and
its grouping braces need a line of their own; the filter writes them over the blank line that follows
`namespace darkhole {` and precedes its closing brace, so that line numbers in warnings stay those of the file."""
import pathlib
import re
import sys

path = pathlib.Path(sys.argv[1])
room = path.parent.name if path.parent.name != "darkhole" else "core"
lines = path.read_text().split("\n")
opening = re.compile(r"namespace darkhole(::sphere)? \{")
closing = re.compile(r"\}  // namespace darkhole(::sphere)?")
out = []
i = 0
while i < len(lines):
    line = lines[i]
    if opening.fullmatch(line):
        out.append(f"{line} /** \\addtogroup {room}")
        if i + 1 < len(lines) and not lines[i + 1].strip():
            i += 1
        out.append(" \\{ */")
    elif closing.fullmatch(line):
        if out and not out[-1].strip():
            out.pop()
        out += ["/** \\} */", line]
    else:
        out.append(line)
    i += 1
sys.stdout.write("\n".join(out))
