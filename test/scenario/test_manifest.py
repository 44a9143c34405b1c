"""The manifest: every parameter of a case on one line, read back exactly; bad ones refused."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from offemma_planner.core.vehicle import VehicleSpec
from offemma_planner.scenario.cli import main as scenario_main
from offemma_planner.scenario.model import ManifestError, load_manifest, load_settings


def test_manifest_round_trips(suite: Path):
    manifest = load_manifest(suite / 'manifest.yaml')
    assert manifest.to_text() == (suite / 'manifest.yaml').read_text()
    assert manifest.settings == load_settings()
    case = manifest.cases[1]
    assert case.scene_type == 'dynamic'
    assert (case.obstacle.vx, case.obstacle.vy) != (0.0, 0.0)
    assert 1.0 <= (case.obstacle.vx ** 2 + case.obstacle.vy ** 2) ** 0.5 <= 2.0


def test_a_manifest_from_before_the_vehicle_spec_loads_with_the_default(suite: Path,
                                                                      tmp_path: Path):
    def older(data):
        data['settings'].pop('vehicle')
        for case in data['cases']:
            case.pop('blind_avoids')
            case.pop('suite_seed')

    manifest = load_manifest(edited(suite, tmp_path, older))
    assert manifest.settings.vehicle == VehicleSpec()
    assert manifest.cases[0].blind_avoids is None
    assert load_manifest(suite).settings.vehicle.as_dict() == yaml.safe_load(
        (suite / 'manifest.yaml').read_text())['settings']['vehicle']


def edited(suite: Path, tmp_path: Path, edit) -> Path:
    data = yaml.safe_load((suite / 'manifest.yaml').read_text())
    edit(data)
    path = tmp_path / 'manifest.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(('edit', 'message'), [
    (lambda d: d.update(offemma_scenario_manifest=9), 'not an offemma-scenario manifest'),
    (lambda d: d['cases'][0]['obstacle'].update(kind='dragon'), 'case static_000: obstacle kind'),
    (lambda d: d['cases'][0]['obstacle'].update(mass=3), 'unknown obstacle keys mass'),
    (lambda d: d['cases'][1].update(decision_frames=[99]), 'case dynamic_000: decision_frames'),
    (lambda d: d['cases'][2].pop('anchor_stamp'), 'case sudden_000: missing keys anchor_stamp'),
    (lambda d: d['cases'][0].update(bag='../elsewhere.bag'), 'inside the suite folder'),
    (lambda d: d['settings']['vehicle'].update(half_width_m=-1), 'half_width_m'),
    (lambda d: d.update(cases=[]), 'no cases'),
    (lambda d: d['settings']['case'].update(warmup_s=-1.0), 'lead_in_s and warmup_s 0 to 60 s'),
    (lambda d: d['settings']['output']['kind_labels'].update(dragon='obstacle'),
     'output.kind_labels must name kinds'),
    (lambda d: d['settings']['output']['kind_labels'].update(pole='lava'),
     "output.kind_labels.pole: 'lava' is not a label of the legend"),
])
def test_bad_manifests_are_one_line_errors(suite: Path, tmp_path: Path, capsys, edit, message):
    path = edited(suite, tmp_path, edit)
    with pytest.raises(ManifestError, match=message.replace('(', r'\(')):
        load_manifest(path)
    assert scenario_main(['build', str(tmp_path / 'out'), '--manifest', str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and message in err
    assert not (tmp_path / 'out').exists()


def test_unreadable_manifests(tmp_path: Path):
    with pytest.raises(ManifestError, match='cannot read'):
        load_manifest(tmp_path / 'nothing.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('cases: [unclosed')
    with pytest.raises(ManifestError, match='not valid YAML'):
        load_manifest(bad)
