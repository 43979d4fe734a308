#!/usr/bin/env python3
"""Validate JUnit XML files against tests/peers/junit.xsd (the Ant/Jenkins JUnit schema) with
the xmlschema package, an XML Schema 1.0 validator independent of northbench; then print, as
JSON, each test case's suite, name and failure or error (kind, type, message), for the test to
check the content too.

    python3 tests/peers/junit_validate.py FILE.xml...
"""
import json
import os
import sys
import xml.etree.ElementTree as ET

import xmlschema

XSD = os.path.join(os.path.dirname(os.path.abspath(__file__)), "junit.xsd")


def main():
    schema = xmlschema.XMLSchema(XSD)
    out = []
    for path in sys.argv[1:]:
        schema.validate(path)  # raises with the line and the rule broken
        root = ET.parse(path).getroot()
        for suite in root.iter("testsuite"):
            for case in suite.iter("testcase"):
                bad = next((c for c in case if c.tag in ("failure", "error")), None)
                out.append({
                    "file": path,
                    "suite": suite.get("name"),
                    "tests": int(suite.get("tests")),
                    "failures": int(suite.get("failures")),
                    "name": case.get("name"),
                    "classname": case.get("classname"),
                    "kind": None if bad is None else bad.tag,
                    "type": None if bad is None else bad.get("type"),
                    "message": None if bad is None else bad.get("message"),
                })
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
