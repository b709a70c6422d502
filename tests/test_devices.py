"""Host-device setup (hydrojax.devices): the device count and the XLA CPU options, only where asked, only flags the
installed jaxlib knows, never over the user's own. Each check runs in a fresh process (the flags act only before
JAX starts)."""
import json
import os
import subprocess
import sys

from hydrojax.devices import CPU_FLAGS, DEVICE_FLAG, _jaxlib_knows

_SETUP = ("import json, os, hydrojax as hj\n"
          "n = hj.use_host_devices({n})\n"
          "import jax\n"
          "print(json.dumps(dict(n=n, devices=len(jax.devices('cpu')), flags=os.environ.get('XLA_FLAGS', ''))))")


def _fresh(n=None, xla_flags=""):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "HYDROJAX_HOST_DEVICES")}
    env["XLA_FLAGS"] = xla_flags
    r = subprocess.run([sys.executable, "-c", _SETUP.format(n=n)], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_the_count_and_the_cpu_options_are_set_and_jax_starts_with_them():
    out = _fresh(n=3)
    assert out["n"] == 3 and out["devices"] == 3 and f"--{DEVICE_FLAG}=3" in out["flags"].split()
    for flag, value in CPU_FLAGS.items():               # set where this jaxlib knows the flag (it does today)
        assert (f"--{flag}={value}" in out["flags"].split()) == _jaxlib_knows(flag)


def test_the_users_own_settings_are_kept():
    flag = next(iter(CPU_FLAGS))
    out = _fresh(xla_flags=f"--{DEVICE_FLAG}=1 --{flag}=")
    assert out["n"] == 1 and out["devices"] == 1
    assert [f for f in out["flags"].split() if flag in f] == [f"--{flag}="]


def test_a_flag_the_jaxlib_does_not_name_is_never_set():
    assert not _jaxlib_knows("xla_cpu_no_such_option_hydrojax")
    assert _jaxlib_knows(DEVICE_FLAG)                   # every jaxlib names the device-count flag


def test_a_users_count_still_gets_the_cpu_options():
    out = _fresh(xla_flags=f"--{DEVICE_FLAG}=2")
    assert out["n"] == 2 and out["devices"] == 2
    assert all((f"--{k}={v}" in out["flags"].split()) == _jaxlib_knows(k) for k, v in CPU_FLAGS.items())
