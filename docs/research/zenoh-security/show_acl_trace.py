import time, json
from seclib import *
import zenoh
zenoh.init_log_from_env_or("warn,zenoh::net::routing::interceptor=trace")
ep = f"tcp/127.0.0.1:{free_port()}"
DICT = HERE/"run"/"users.txt"
rd = with_usrpwd(base("router", listen=[ep]), dictionary_file=DICT)
rd["access_control"] = run_acl("demo", {"sim": ["sim/**"], "planner": ["planner/**"]}, by="usernames")
r, err, _ = open_session(rd); print("router", err)
pl, err, _ = open_session(with_usrpwd(base("client", connect=[ep]), user="planner", password="planner-secret"))
print("--- planner put on sim stream", flush=True)
pl.put("evp/demo/sim/state", b"x"); time.sleep(0.3)
print("--- planner sub on evp/**", flush=True)
s = pl.declare_subscriber("evp/**", lambda s: None); print("declare returned", s, flush=True); time.sleep(0.3)
print("--- bad acl message name", flush=True)
bad = json.loads(json.dumps(rd)); bad["listen"]["endpoints"]=[f"tcp/127.0.0.1:{free_port()}"]; bad["access_control"]["rules"][0]["messages"].append("publish")
print(open_session(bad)[1])
bad = json.loads(json.dumps(rd)); bad["listen"]["endpoints"]=[f"tcp/127.0.0.1:{free_port()}"]; bad["access_control"]["policies"][0]["subjects"]=["nope"]
print(open_session(bad)[1])
