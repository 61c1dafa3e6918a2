#!/bin/bash
# Runs every prototype check (about 1.5 min on 2 cores). bench_tls.py separately (~40 s).
set -e
cd "$(dirname "$0")"
export PYTHONPATH="$PWD/pylib"
PY=/work/main/.venv/bin/python
[ -d pylib/cryptography ] || $PY -m pip install -q --target pylib cryptography==50.0.2
$PY make_certs.py certs/ec --services sim,planner,recorder,r2sim
$PY make_certs.py certs/rsa --key rsa
$PY make_certs.py certs/ec-sec1 --key-format traditional
$PY make_certs.py certs/rsa-pkcs1 --key rsa --key-format traditional
$PY make_certs.py certs/other --ca-name other-ca
for t in check_tls.py check_usrpwd.py check_acl.py check_acl_interfaces.py check_misc.py; do
  echo "== $t"; timeout 300 $PY $t 2>&1 | grep -E "PASS|FAIL|passed|saw" | grep -v "^PASS" || true
done
