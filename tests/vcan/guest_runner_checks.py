"""Run inside the vcan-vm guest by test_runner.py: report cwd, identity and
environment, and try writes to a read-only host path and to a --rw dir.

    guest_runner_checks.py RO_DIR RW_DIR LEAK_PATH

Prints one JSON object; the host-side test makes the assertions.
"""

import json
import os
import sys

ro_dir, rw_dir, leak_path = sys.argv[1:4]


def try_write(path, text):
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "w") as f:
            f.write(text)
        with open(path) as f:
            return f.read() == text
    except OSError as e:
        return "%s: %s" % (type(e).__name__, e)


report = {
    "cwd": os.getcwd(),
    "uid": os.getuid(),
    "env": dict(os.environ),
    "ro_existing_before": open(os.path.join(ro_dir, "existing.txt")).read(),
    "writes": {
        "ro_existing": try_write(os.path.join(ro_dir, "existing.txt"), "changed in the VM\n"),
        "ro_new": try_write(os.path.join(ro_dir, "new.txt"), "new in the VM\n"),
        "leak": try_write(leak_path, "leaked?\n"),
        "rw_new": try_write(os.path.join(rw_dir, "new.txt"), "written in the VM\n"),
        "rw_nested": try_write(os.path.join(rw_dir, "a", "b", "c.txt"), "nested\n"),
        "rw_existing": try_write(os.path.join(rw_dir, "existing.txt"), "rewritten in the VM\n"),
    },
    "rw_removed": None,
}
try:
    os.remove(os.path.join(rw_dir, "remove-me.txt"))
    report["rw_removed"] = True
except OSError as e:
    report["rw_removed"] = str(e)
json.dump(report, sys.stdout)
