import time
from seclib import *
import zenoh
zenoh.init_log_from_env_or("error")
ep = f"tcp/127.0.0.1:{free_port()}"
rd = base("router", listen=[ep]); rd["access_control"] = run_acl("demo", {"lo": ["sim/**"]}, by="interfaces")
r, err, _ = open_session(rd); got=[]
r.declare_subscriber("**", lambda s: got.append(str(s.key_expr)))
c, err, _ = open_session(base("client", connect=[ep])); time.sleep(0.3)
c.put("evp/demo/sim/x", b"1"); c.put("evp/demo/planner/x", b"1"); time.sleep(0.5)
print("interfaces ['lo'] subject; router saw:", got)
c.close(); r.close()
