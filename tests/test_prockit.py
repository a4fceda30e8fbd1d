"""The test helpers' process teardown and the leftover-process guard, on real processes."""

import os
import subprocess

from prockit import SESSION_MARK, leftover_processes, stop_group, wait_until


def _alive(pid):
    """True while ``pid`` is a live (not zombie) process."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_the_session_mark_is_set_for_every_child():
    assert os.environ[SESSION_MARK] == str(os.getpid())


def test_guard_finds_an_orphaned_grandchild_and_a_live_child():
    # sh starts a sleep in the background and exits: the sleep is reparented away from us,
    # so only the inherited session mark ties it to this session.
    sh = subprocess.run(["sh", "-c", "sleep 300 >/dev/null 2>&1 & echo $!"], capture_output=True,
                        text=True, check=True, timeout=30)
    orphan = int(sh.stdout)
    child = subprocess.Popen(["sleep", "300"], start_new_session=True)
    try:
        found = {pid for pid, _ in leftover_processes(os.getpid())}
        assert {orphan, child.pid} <= found
        assert os.getpid() not in found
    finally:
        os.kill(orphan, 9)
        stop_group(child, grace=0)
    wait_until(lambda: not _alive(orphan), timeout=10, what="the orphan to die")
    left = {pid for pid, _ in leftover_processes(os.getpid())}
    assert orphan not in left
    assert child.pid not in left


def test_stop_group_ends_what_the_child_started_too():
    # The shell's background sleep is in the shell's process group, not a child of ours.
    proc = subprocess.Popen(["sh", "-c", "sleep 300 & echo $! ; wait"], stdout=subprocess.PIPE,
                            text=True, start_new_session=True)
    grandchild = int(proc.stdout.readline())
    assert _alive(grandchild)
    stop_group(proc, grace=5.0)
    proc.stdout.close()
    assert proc.returncode is not None
    wait_until(lambda: not _alive(grandchild), timeout=10, what="the grandchild to die")


def test_stop_group_of_a_child_that_exited_kills_its_remaining_group():
    proc = subprocess.Popen(["sh", "-c", "sleep 300 >/dev/null 2>&1 & echo $!"],
                            stdout=subprocess.PIPE, text=True, start_new_session=True)
    grandchild = int(proc.stdout.readline())
    proc.wait(timeout=30)  # the shell is gone; its sleep lives on in its group
    assert _alive(grandchild)
    stop_group(proc, grace=5.0)
    proc.stdout.close()
    wait_until(lambda: not _alive(grandchild), timeout=10, what="the group's rest to die")
