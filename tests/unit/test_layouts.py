"""The shipped Foxglove and PlotJuggler layouts name topics the nodes publish and fields their
messages have (checked against the message definitions: bhm_msgs' `.msg` files and the Jazzy
typestore), so that no plot of them is silently empty."""
from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Iterator

import pytest
from rosbags.typesys.store import Nodetype

from bhm_nodes.recordings.recording import typestore

CONFIG = Path(__file__).resolve().parents[2] / 'config'
# What each relative output topic carries (README's topic table; ground_relay republishes the
# same types under bhm/ground/...).
OUTPUTS = {
    'bhm/soc': 'bhm_msgs/msg/SocEstimate',
    'bhm/eod': 'bhm_msgs/msg/EodPrediction',
    'bhm/battery_state': 'sensor_msgs/msg/BatteryState',
    'bhm/aircraft/eod': 'bhm_msgs/msg/EodPrediction',
}
TOPICS = {f'/b1/{t}': k for t, k in OUTPUTS.items()}
TOPICS.update({f'/b1/bhm/ground/{t.removeprefix("bhm/")}': k for t, k in OUTPUTS.items()})
STORE = typestore()
# Foxglove message path: /topic, optional {field==value} filters, then .field or [index] parts.
FOXGLOVE_PATH = re.compile(r'^(?P<topic>/[^{.\[]+)(?P<filters>(\{[^}]*\})*)(?P<fields>.*)$')


def field_kind(typename: str, parts: list[str]) -> tuple[Any, Any]:
    """The (nodetype, detail) of field `parts` of `typename`; KeyError naming what is missing."""
    kind: tuple[Any, Any] = (Nodetype.NAME, typename)
    for part in parts:
        if kind[0] == Nodetype.NAME:
            fields = dict(STORE.fielddefs[kind[1]][1])
            if part not in fields:
                msg = f'{kind[1]} has no field {part!r} (fields: {sorted(fields)})'
                raise KeyError(msg)
            kind = fields[part]
        elif kind[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE) and part.isdigit():
            kind = kind[1][0]
        else:
            raise KeyError(f'{part!r} of a {kind[0].name} field of {typename}')
    return kind


def check_field(topic: str, parts: list[str]) -> None:
    assert topic in TOPICS, f'{topic} is not a topic the nodes publish ({sorted(TOPICS)})'
    kind = field_kind(TOPICS[topic], parts)
    assert kind[0] != Nodetype.NAME, f'{topic} {".".join(parts)} is a message, not a value'


def foxglove_paths(layout: dict[str, Any]) -> Iterator[tuple[str, str]]:
    """(panel id, message path) of every panel that plots or shows a field."""
    for panel, config in layout['configById'].items():
        for entry in config.get('paths', []):
            yield panel, entry['value']
        for key in ('path', 'topicPath'):
            if key in config:
                yield panel, config[key]


def test_the_foxglove_layout_names_real_topics_fields_and_filters() -> None:
    layout = json.loads((CONFIG / 'foxglove_layout.json').read_text(encoding='utf-8'))
    paths = list(foxglove_paths(layout))
    assert len(paths) >= 12
    for panel, path in paths:
        m = FOXGLOVE_PATH.match(path)
        assert m, f'{panel}: {path!r} is not a message path'
        topic = m['topic']
        for condition in re.findall(r'\{([^}]*)\}', m['filters']):
            field, value = condition.split('==')
            check_field(topic, field.split('.'))
            # A method filter names a method the prognoser has.
            if field == 'method':
                assert json.loads(value) in ('unscented', 'monte_carlo',
                                             'voltage_sim_mean_power', 'soc_slope_ema')
        parts = [p for p in re.split(r'[.\[\]]', m['fields']) if p]
        assert parts, f'{panel}: {path!r} names no field'
        check_field(topic, parts)
    # Every panel of the tree is configured and every configured panel is in the tree.
    def leaves(node: Any) -> Iterator[str]:
        if isinstance(node, str):
            yield node
        else:
            yield from leaves(node['first'])
            yield from leaves(node['second'])
    assert sorted(leaves(layout['layout'])) == sorted(layout['configById'])
    shown = {path for _, path in paths}
    for wanted in ('/b1/bhm/soc.soc_lower', '/b1/bhm/soc.voltage_pred_v',
                   '/b1/bhm/eod{method=="unscented"}.rul_upper_s',
                   '/b1/bhm/eod{method=="unscented"}.warning'):
        assert wanted in shown


def test_the_plotjuggler_layout_names_real_topics_and_fields() -> None:
    root = ET.parse(CONFIG / 'plotjuggler_layout.xml').getroot()
    curves = [c.get('name', '') for c in root.iter('curve')]
    assert len(curves) >= 12
    for name in curves:
        # PlotJuggler's ROS 2 series: /topic/field/subfield (arrays as .../field[0]).
        topic = max((t for t in TOPICS if name.startswith(t + '/')), key=len, default='')
        assert topic, f'curve {name!r} is on no topic the nodes publish'
        check_field(topic, [p for p in re.split(r'[/\[\]]', name[len(topic) + 1:]) if p])
    selected = root.find('.//plugin[@ID="ROS2 Topic Subscriber"]/selected_topics')
    assert selected is not None
    topics = set(selected.get('value', '').split(';'))
    assert topics <= set(TOPICS)
    assert {c.rsplit('/', 1)[0] for c in curves} <= topics   # every curve's topic subscribed


@pytest.mark.parametrize('bad', ['/b1/bhm/soc.no_such_field', '/b1/bhm/nothing.soc',
                                 '/b1/bhm/soc.header'])
def test_the_check_catches_a_wrong_path(bad: str) -> None:
    m = FOXGLOVE_PATH.match(bad)
    assert m
    with pytest.raises((AssertionError, KeyError)):
        check_field(m['topic'], [p for p in m['fields'].split('.') if p])
