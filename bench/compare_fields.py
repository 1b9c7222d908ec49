"""Distance vs time-to-collision field on the same path (thesis 7.2, fig. 7.5), side by side.

The thesis claims the TTC field is less oscillatory than the distance field but needs more
gain.

Run: ``.venv/bin/python bench/compare_fields.py [--scenario room_ee_ttc] [--duration S]``.

The scenario is simulated twice with ``cell simulate``'s cores: as shipped (every obstacle
on the TTC field) and with every obstacle switched to the distance field (same path, same
gains otherwise). From the ground-truth clearance and the commanded torques of each bag
(read back with rosbags through ``leader_follower_cell.report.extract``) it prints, while the tool
is in the influence zone (clearance < ``--zone`` m):

- reversals: local extrema of the clearance with a swing of at least 0.5 mm (bounces),
- clearance total variation per second in the zone [mm/s] (how much it moves back and forth),
- the clearance's dominant residual oscillation: RMS of clearance minus its 100 ms moving
  average [mm],
- min clearance [mm], peak |tau_i| / tau_max_i, RMS of d(tau)/dt [N m/s] (effort chatter),
  torque saturation share.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import sys
import tempfile

import numpy as np
import yaml

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from cell.core.scenario import scenario_path  # noqa: E402
from leader_follower_cell.report import extract  # noqa: E402
from leader_follower_cell.simulate import simulate  # noqa: E402


def _distance_variant(src: Path, dst: Path) -> Path:
    """The scenario with every obstacle (and the default) on the distance field."""
    doc = yaml.safe_load(src.read_text())
    doc['name'] = doc['name'] + '_distance_field'
    doc.setdefault('controller', {})['field_default'] = 'distance'
    for ob in doc.get('obstacles', []):
        ob['field'] = 'distance'
    dst.write_text(yaml.safe_dump(doc, sort_keys=False))
    return dst


def _reversals(d: np.ndarray, swing_m: float) -> int:
    """Local extrema of d whose swing from the previous extremum is at least swing_m."""
    count, last, direction = 0, d[0], 0
    for x in d[1:]:
        if direction >= 0 and x < last - swing_m:
            count += direction > 0
            direction, last = -1, x
        elif direction <= 0 and x > last + swing_m:
            count += direction < 0
            direction, last = 1, x
        elif (direction > 0 and x > last) or (direction < 0 and x < last):
            last = x
    return count


def _row(bag: Path, zone_m: float) -> dict[str, float]:
    s = extract(bag).series
    t, d = s.clearance_t_s, s.min_clearance_m
    dt = float(np.median(np.diff(t)))
    inz = d < zone_m
    w = max(int(round(0.1 / dt)), 1)
    smooth = np.convolve(d, np.ones(w) / w, mode='same')
    resid = (d - smooth)[inz][w:-w] if inz.sum() > 2 * w else np.zeros(1)
    tz = inz.sum() * dt
    tau = s.torque_nm
    dtau = np.diff(tau, axis=0) / np.diff(s.t_s)[:, None]
    return {
        'time in zone s': tz,
        'reversals (>= 0.5 mm)': float(_reversals(d[inz], 5e-4)) if inz.any() else 0.0,
        'clearance variation mm/s': (float(np.abs(np.diff(d))[inz[1:]].sum()) * 1e3 / tz
                                     if tz else 0.0),
        'residual oscillation rms mm': float(np.sqrt(np.mean(resid ** 2))) * 1e3,
        'min clearance mm': float(d.min()) * 1e3,
        'peak |tau|/tau_max': float(np.max(np.abs(tau) / s.effort_limit_nm)),
        'rms dtau/dt N m/s': float(np.sqrt(np.mean(dtau ** 2))),
        'torque saturation %': 100.0 * float(np.mean(np.any(
            np.abs(tau) >= 0.999 * s.effort_limit_nm, axis=1))),
    }


def main() -> None:
    """Simulate both fields and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--scenario', default='room_ee_ttc')
    ap.add_argument('--duration', type=float, default=None)
    ap.add_argument('--zone', type=float, default=0.2, help='influence zone [m]')
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix='fields-') as tmp:
        src = scenario_path(args.scenario)
        runs = {'ttc (as shipped)': src,
                'distance field': _distance_variant(src, Path(tmp) / 'distance.yaml')}
        rows = {}
        for label, path in runs.items():
            out = Path(tmp) / label.split()[0]
            simulate(path, out=out, duration_s=args.duration, report=False, plots=False,
                     quiet=True)
            rows[label] = _row(out, args.zone)
    keys = list(next(iter(rows.values())))
    print(f'{args.scenario}: the same path with each field, in the zone clearance < '
          f'{args.zone} m')
    print(f'{"":30s}' + ''.join(f'{k:>20s}' for k in rows))
    for k in keys:
        print(f'{k:30s}' + ''.join(f'{rows[label][k]:20.3f}' for label in rows))


if __name__ == '__main__':
    main()
