"""Regenerate the tables of docs/RESULTS.md from the CSVs in docs/results
(written by `rssi-locator experiment ...`): `python3 docs/render_tables.py`.
Each table is found by its header line and replaced whole."""
import csv
import os

HERE = os.path.dirname(os.path.abspath(__file__))


def num(v):
    """Three significant figures at most, whole metres from 100 up."""
    v = float(v)
    if v != v:
        return 'NaN'
    if abs(v) >= 100:
        return str(int(round(v)))
    if abs(v) >= 10:
        return f'{v:.1f}'
    return f'{v:.2f}'


def pct(v):
    return f'{round(100 * float(v))} %'


def col(name, fmt=str):
    return lambda r: fmt(r[name])


def one_decimal(v):
    return f'{float(v):.1f}'


def whole(v):
    return str(int(round(float(v))))


def pair(median, p90):
    """A median and a p90 in one cell, as the realistic table shows them."""
    return lambda r: f'{one_decimal(r[median])} / {whole(r[p90])}'


ERRORS = [('median (m)', col('median_m', num)), ('p90 (m)', col('p90_m', num)),
          ('success', col('success_rate', pct))]
SOLVE_CRB = [('solve/leg (ms)', col('mean_solve_ms', num)), ('CRB RMS (m)', col('crb_rms_m', num))]

# (CSV, columns, which rows); each column is (heading, cell of a CSV row).
TABLES = [
    ('legs.csv',
     [('legs', col('legs')), ('method', col('method')), ('RMSE (m)', col('rmse_m', num))]
     + ERRORS + SOLVE_CRB,
     lambda r: r['legs'] in ('1', '5', '10')),
    ('snr.csv',
     [('reading', col('reading')), ('SNR (dB)', col('snr_db')),
      ('σ told (dB)', col('estimator_sigma_db', num)), ('method', col('method')),
      ('RMSE (m)', col('rmse_m', num))] + ERRORS + SOLVE_CRB,
     None),
    ('sigma.csv',
     [('noise', col('noise')), ('σ (dB)', col('sigma_db')), ('start', col('start')),
      ('legs', col('legs')), ('method', col('method')), ('RMSE (m)', col('rmse_m', num))]
     + ERRORS + SOLVE_CRB,
     None),
    ('planning.csv',
     [('noise', col('noise')), ('σ (dB)', col('sigma_db')), ('legs', col('legs')),
      ('method', col('method'))] + ERRORS
     + [('mean legs flown', col('mean_legs_flown', lambda v: f'{float(v):.1f}')),
        ('mean distance (m)', col('mean_distance_m', lambda v: str(round(float(v))))),
        ('ellipse coverage', col('coverage', pct)),
        ('CRB median (m)', col('crb_median_m', num))],
     None),
    ('planning_bounds.csv',
     [('noise', col('noise')), ('σ (dB)', col('sigma_db')), ('ideal flight (m)', col('flight_m')),
      ('CRB RMS (m)', col('crb_rms_m', num)),
      ('median error of a circular Gaussian with that RMS (m)', col('gaussian_median_m', num))],
     None),
    ('realistic.csv',
     [('scenario', col('scenario')), ('row', col('row')),
      ('< 20 m', col('success_20m', pct)), ('< 50 m', col('success_50m', pct)),
      ('median m', col('median_m', one_decimal)), ('p90 m', col('p90_m', whole)),
      ('coverage', col('coverage', lambda v: pct(v) if v else '–')),
      ('legs', col('mean_legs_flown', lambda v: f'{float(v):.2f}')),
      ('grid_fit median / p90 m', pair('grid_fit_median_m', 'grid_fit_p90_m')),
      ('centroid median / p90 m', pair('centroid_median_m', 'centroid_p90_m')),
      ('beats grid_fit', col('beats_grid_fit', pct))],
     None),
]


def line(cells):
    return '| ' + ' | '.join(cells) + ' |'


def render(csv_name, columns, keep):
    with open(os.path.join(HERE, 'results', csv_name)) as f:
        rows = [r for r in csv.DictReader(f) if keep is None or keep(r)]
    header = line([h for h, _ in columns])
    body = [line([cell(r) for _, cell in columns]) for r in rows]
    return header, ['|' + '---|' * len(columns)] + body


def main():
    path = os.path.join(HERE, 'RESULTS.md')
    with open(path) as f:
        lines = f.read().split('\n')
    tables = dict(render(*t) for t in TABLES)
    out, i = [], 0
    while i < len(lines):
        out.append(lines[i])
        if lines[i] in tables:
            out.extend(tables[lines[i]])
            i += 1
            while i < len(lines) and lines[i].startswith('|'):
                i += 1
            continue
        i += 1
    with open(path, 'w') as f:
        f.write('\n'.join(out))
    print('ok')


if __name__ == '__main__':
    main()
