#!/usr/bin/env python3
"""Counts the library's public names in Doxygen's XML (build/docs/xml) and how many carry a comment: classes and
structs, their public members, and the functions, variables, types and enums of the darkhole namespaces (detail and
private nested classes left out). Usage: count_documented.py XML_DIR."""
import pathlib
import sys
import xml.etree.ElementTree as ET


def documented(node):
    return any("".join(node.find(tag).itertext()).strip() for tag in ("briefdescription", "detaileddescription")
               if node.find(tag) is not None)


def main():
    xml = pathlib.Path(sys.argv[1])
    declared = commented = 0
    missing = []
    hidden = set()  # classes nested in a class's private part
    roots = [ET.parse(path).getroot() for path in sorted(xml.glob("*.xml"))]
    for root in roots:
        for inner in root.iter("innerclass"):
            if inner.get("prot") != "public":
                hidden.add(inner.get("refid"))
    for root in roots:
        for compound in root.iter("compounddef"):
            kind, name = compound.get("kind"), compound.findtext("compoundname") or ""
            if "detail" in name.split("::") or kind not in ("class", "struct", "union", "namespace") or compound.get("id") in hidden:
                continue
            names = [] if kind == "namespace" else [(name, compound)]
            for member in compound.iter("memberdef"):
                if member.get("prot") == "public" and member.get("kind") in ("function", "variable", "typedef", "enum", "friend"):
                    names.append((f"{name}::{member.findtext('name')}", member))
            for full, node in names:
                declared += 1
                if documented(node):
                    commented += 1
                else:
                    missing.append(full)
    print(f"{commented} of {declared} public names documented")
    for name in missing:
        print("  undocumented:", name)


if __name__ == "__main__":
    main()
