"""An env built in a process forked after JAX started raises a clear error (its
first JAX call would hang) naming the start methods that work."""

import os
import signal

import mjmarl


def test_building_an_env_in_a_fork_after_jax_started_raises():
    mjmarl.parallel_env("picking-2ag-easy").reset(seed=0)  # JAX has started here
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: report what building an env does, never hang
        signal.alarm(30)
        try:
            mjmarl.make_batch("picking-2ag-easy", 1)
            msg = b"built"
        except RuntimeError as e:
            msg = str(e).encode()
        os.write(w, msg[:4000])
        os._exit(0)
    os.close(w)
    out = os.read(r, 4096).decode()
    os.close(r)
    os.waitpid(pid, 0)
    assert "forked after JAX started" in out and "forkserver" in out
