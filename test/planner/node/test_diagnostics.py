"""node_diagnostics: the planner status carries the frames in flight, the statuses come in
the published order, and an openai backend adds its servers."""

from __future__ import annotations

from offemma_msgs_py.diagnostics import ERROR, OK, WARN
from offemma_planner.backends import make_backend
from offemma_planner.node.diagnostics import planner_node_statuses
from offemma_planner.node.stats import NodeStats, input_status
from offemma_planner.planning.planner import Planner
from offemma_planner.planning.planner_config import PlannerConfig

INPUTS = [input_status('n: odometry input', '/odom', 0.2, 5.0, (1.0, 3.0)),
          input_status('n: image input', '/image', None, None, (1.0, 3.0))]
GUARD = {'name': 'n: plan guard', 'level': OK, 'message': 'off', 'hardware_id': 'guard',
         'values': {}}


def planner(**fields: object) -> Planner:
    config = PlannerConfig(**fields)  # type: ignore[arg-type]
    return Planner(config, make_backend(config))


def test_planner_inputs_and_guard_in_order_with_the_frames_in_flight() -> None:
    stats = NodeStats()
    stats.failed('bad_image: empty')
    statuses = planner_node_statuses('n', stats.snapshot(), planner(), busy_s=2.5,
                                     max_in_flight=4, frames_in_flight=3, inputs=INPUTS,
                                     guard=GUARD)
    assert [s['name'] for s in statuses] == ['n: planner', 'n: odometry input',
                                             'n: image input', 'n: plan guard']
    first = statuses[0]
    assert first['level'] == WARN and first['message'] == 'last frame failed: bad_image: empty'
    assert first['values']['max_in_flight'] == 4 and first['values']['frames_in_flight'] == 3
    assert first['values']['planning_for_s'] == '2.5'
    assert 'servers' not in first['values']
    assert [s['level'] for s in statuses[1:3]] == [OK, WARN]   # never received: awaited
    lost = planner_node_statuses('n', stats.snapshot(), planner(), busy_s=0.0, max_in_flight=1,
                                 frames_in_flight=0, inputs=INPUTS, guard=GUARD,
                                 input_loss='image input lost: no message for 1.5 s')
    assert lost[0]['level'] == ERROR
    assert lost[0]['message'] == 'stop path published: image input lost: no message for 1.5 s'


def test_an_openai_backend_adds_its_servers() -> None:
    served = planner(backend='openai', model='standin',
                     openai_base_url='http://127.0.0.1:1/v1, http://127.0.0.1:2/v1')
    try:
        statuses = planner_node_statuses('n', NodeStats().snapshot(), served, busy_s=0.0,
                                         max_in_flight=1, frames_in_flight=0, inputs=INPUTS,
                                         guard=GUARD)
    finally:
        served.close()
    assert [s['name'] for s in statuses][-1] == 'n: model servers'
    servers = statuses[-1]
    assert servers['message'] == '2 server(s) answering'
    assert statuses[0]['values']['servers'] == '2'
    assert statuses[0]['values']['server_1_url'].startswith('http://127.0.0.1:2/v1')
    assert statuses[0]['message'] == 'idle'
