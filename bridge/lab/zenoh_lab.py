"""`zenoh-lab-config`: the Zenoh side of a multi-host lab, locked down: one router, TLS, a login per program,
and an access-control policy that lets only the named programs put on the keys that fly a vehicle.

    zenoh-lab-config --out lab/zenoh --router 192.0.2.10:7447 [--prefix qball] [--ca-dir DIR]

writes (every file mode 600, the directory 700):
- `ca.pem`, `ca-key.pem` (unless --ca-dir names an existing CA), `router.pem`, `router-key.pem`:
  a private CA and the router's certificate for its address (openssl);
- `router.json5`: router mode, listening on tls/ROUTER only, the logins' dictionary, the policy below;
- `users.txt`: the dictionary (user:password, one per program);
- `<program>.json5` for each program: client mode, connect tls/ROUTER, the CA to check the router
  against, its login. Start each with `--zenoh-config lab/zenoh/<program>.json5`.

The policy (zenoh's access control; default deny, PREFIX the key prefix):

| program           | may put on                                              |
|-------------------|---------------------------------------------------------|
| sitl              | PREFIX/*/mocap/pose, PREFIX/*/truth/pose, PREFIX/*/sitl/status |
| mocap-bridge      | PREFIX/*/mocap/pose, PREFIX/*/mocap/status              |
| outer-loop        | PREFIX/*/outer_loop/status, PREFIX/*/outer_loop/plan    |
| telemetry-bridge  | PREFIX/*/telemetry/**                                   |
| operator          | PREFIX/*/command/mavlink (read by telemetry-bridge --allow-commands) |
| vision-forwarder, viewer | nothing                                          |

Every login may subscribe to, and receive, PREFIX/**. A client without a
login, with a wrong password, or that does not trust the lab's CA cannot
connect; a login putting outside its rows is dropped by the router. Clients
(not peers) so that every sample passes the router, where the policy is
enforced: peers would find each other and talk directly.
"""
from __future__ import annotations

import argparse
import json
import os
import secrets
import shutil
import subprocess
import sys
from pathlib import Path

from bridge import cli
from bridge.keys import DEFAULT_PREFIX

PUTS = {
    "sitl": ("{p}/*/mocap/pose", "{p}/*/truth/pose", "{p}/*/sitl/status"),
    "mocap-bridge": ("{p}/*/mocap/pose", "{p}/*/mocap/status"),
    "outer-loop": ("{p}/*/outer_loop/status", "{p}/*/outer_loop/plan"),
    "telemetry-bridge": ("{p}/*/telemetry/**",),
    "operator": ("{p}/*/command/mavlink",),
    "vision-forwarder": (),
    "viewer": (),
}


def access_control(prefix: str) -> dict:
    """Zenoh's access_control block for this lab's programs (see the module's table). Ids are plain words:
    zenoh 1.10 silently matched nothing for a rule whose id held a ':'."""
    # declare_subscriber both ways: a declared publisher sends only once it has heard of a subscriber.
    rules = [{"id": "subscribe", "permission": "allow", "flows": ["ingress", "egress"],
              "messages": ["declare_subscriber"], "key_exprs": [f"{prefix}/**"]},
             {"id": "receive", "permission": "allow", "flows": ["egress"], "messages": ["put"],
              "key_exprs": [f"{prefix}/**"]}]
    subjects, policies = [], []
    for program, keys in PUTS.items():
        subjects.append({"id": program, "usernames": [program]})
        own = []
        if keys:
            rules.append({"id": f"put_{program}", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                          "key_exprs": [k.format(p=prefix) for k in keys]})
            own = [f"put_{program}"]
        policies.append({"id": program, "subjects": [program], "rules": ["subscribe", "receive", *own]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def _private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)


def _openssl(*args: str) -> None:
    if shutil.which("openssl") is None:
        raise RuntimeError("openssl is needed to make the lab's certificates (apt-get install openssl)")
    subprocess.run(["openssl", *args], check=True, capture_output=True)


def make_certificates(out: Path, host: str, ca_dir: Path | None) -> tuple[Path, Path, Path]:
    """(ca.pem, router.pem, router-key.pem): a private CA (or the given one) and the router's certificate."""
    if ca_dir is None:
        _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-days", "825",
                 "-subj", "/CN=qball lab CA", "-keyout", str(out / "ca-key.pem"), "-out", str(out / "ca.pem"))
        ca, ca_key = out / "ca.pem", out / "ca-key.pem"
    else:
        ca, ca_key = ca_dir / "ca.pem", ca_dir / "ca-key.pem"
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-subj", f"/CN={host}",
             "-keyout", str(out / "router-key.pem"), "-out", str(out / "router.csr"))
    san = f"IP:{host}" if host.replace(".", "").isdigit() else f"DNS:{host}"
    (out / "router.ext").write_text(f"subjectAltName={san},DNS:localhost,IP:127.0.0.1\n"
                                    "extendedKeyUsage=serverAuth\n")
    _openssl("x509", "-req", "-in", str(out / "router.csr"), "-CA", str(ca), "-CAkey", str(ca_key), "-CAcreateserial",
             "-days", "825", "-out", str(out / "router.pem"), "-extfile", str(out / "router.ext"))
    for leftover in ("router.csr", "router.ext", "ca.srl"):
        (out / leftover).unlink(missing_ok=True)
    for f in out.iterdir():
        os.chmod(f, 0o600)
    return ca, out / "router.pem", out / "router-key.pem"


def write_lab(out: Path, router: tuple[str, int], prefix: str = DEFAULT_PREFIX, ca_dir: Path | None = None) -> dict:
    """Write the lab's configuration files into out; return {program: its client config path}."""
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    host, port = router
    ca, cert, key = make_certificates(out, host, ca_dir)
    passwords = {program: secrets.token_urlsafe(24) for program in PUTS}
    _private(out / "users.txt", "".join(f"{u}:{p}\n" for u, p in passwords.items()))
    endpoint = f"tls/{host}:{port}"
    router_cfg = {
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": "router", "password": secrets.token_urlsafe(24),
                                          "dictionary_file": str((out / "users.txt").resolve())}},
                      "link": {"tls": {"listen_private_key": str(key.resolve()),
                                       "listen_certificate": str(cert.resolve()),
                                       "root_ca_certificate": str(ca.resolve())}}},
        "access_control": access_control(prefix),
    }
    _private(out / "router.json5", json.dumps(router_cfg, indent=2))
    written = {}
    for program, password in passwords.items():
        client = {"mode": "client", "connect": {"endpoints": [endpoint]}, "listen": {"endpoints": []},
                  "scouting": {"multicast": {"enabled": False}},
                  "transport": {"auth": {"usrpwd": {"user": program, "password": password}},
                                "link": {"tls": {"root_ca_certificate": str(ca.resolve())}}}}
        path = out / f"{program}.json5"
        _private(path, json.dumps(client, indent=2))
        written[program] = path
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="zenoh-lab-config", description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="directory to write the lab's files into")
    ap.add_argument("--router", required=True, type=cli.host_port, metavar="HOST:PORT",
                    help="the address the router listens on, as the other hosts reach it")
    ap.add_argument("--prefix", type=cli.key_chunk, default=DEFAULT_PREFIX, help="the key prefix the lab uses")
    ap.add_argument("--ca-dir", help="an existing CA (ca.pem, ca-key.pem) to sign the router's certificate with")
    args = ap.parse_args(argv)
    try:
        written = write_lab(Path(args.out), args.router, args.prefix, Path(args.ca_dir) if args.ca_dir else None)
    except (OSError, RuntimeError, subprocess.CalledProcessError) as e:
        print(f"zenoh-lab-config: {e}", file=sys.stderr)
        return 2
    print(f"zenoh-lab-config: {args.out}/router.json5 (start it with: zenoh-router --config {args.out}/router.json5); "
          f"client configs: {', '.join(str(p) for p in written.values())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
