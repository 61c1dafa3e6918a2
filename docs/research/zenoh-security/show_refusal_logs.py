from seclib import *
import zenoh
zenoh.init_log_from_env_or("warn")
ec, other = HERE/"certs/ec", HERE/"certs/other"
ep = f"tls/127.0.0.1:{free_port()}"
r, err, t = open_session(with_tls(base("router", listen=[ep]), tls_listen(ec)))
print("--- other CA client cert", flush=True)
cfg = with_tls(base("client", connect=[ep], connect_timeout_ms=1500), {"root_ca_certificate": str(ec/"ca.pem"), "connect_private_key": str(other/"sim.key"), "connect_certificate": str(other/"sim.pem"), "enable_mtls": True})
print(open_session(cfg)[1], flush=True)
print("--- untrusted router", flush=True)
print(open_session(with_tls(base("client", connect=[ep], connect_timeout_ms=1500), tls_connect(other, "sim")))[1], flush=True)
print("--- tcp", flush=True)
print(open_session(base("client", connect=[ep.replace("tls/","tcp/")], connect_timeout_ms=1500))[1], flush=True)
print("--- missing file", flush=True)
print(open_session(with_tls(base("client", connect=[ep], connect_timeout_ms=1500), {**tls_connect(ec, "sim"), "connect_certificate": "/nope.pem"}))[1], flush=True)
print("--- router missing file", flush=True)
print(open_session(with_tls(base("router", listen=[f"tls/127.0.0.1:{free_port()}"]), {**tls_listen(ec), "listen_certificate": "/nope.pem"}))[1], flush=True)
print("--- router tls without certs", flush=True)
print(open_session(base("router", listen=[f"tls/127.0.0.1:{free_port()}"]))[1], flush=True)
print("--- unknown key", flush=True)
print(open_session(with_tls(base("client", connect=[ep], connect_timeout_ms=1500), {**tls_connect(ec, "sim"), "bogus": 1}))[1], flush=True)
