"""pgnn: the velocity models as a Zenoh queryable. Query evp/<run>/pgnn/speed with a SpeedRequest (depth, model); reply: SpeedReply (speed, t_traj = depth / speed, extrapolated, or error)."""

from evplanner.bus.service import main_for
from evplanner.nodes.serve import table_spec


def _serve(node, args):
    from evplanner.messages import SpeedReply
    from evplanner.pgnn.speeds import MODELS, answer, model

    for name in MODELS:
        model(name)  # load before the first query, not during it

    def handle(req):
        if req is None:
            return SpeedReply(depth_m=float("nan"), model="", error="request is not a SpeedRequest")
        return answer(req.depth_m, req.model)

    node.serve_queries("pgnn/speed", handle)


SPEC = table_spec("pgnn", _serve, __doc__)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
