"""Regenerate the tables of docs/RESULTS.md from the CSVs in docs/results
(written by `rssi-locator experiment ...`): `python3 docs/render_tables.py`.
Each table is found by its header line and replaced whole."""
import csv, re, sys
import os
HERE=os.path.dirname(os.path.abspath(__file__))
R=os.path.join(HERE,'results')+'/'
def f(v):
    v=float(v)
    if v!=v: return 'NaN'
    a=abs(v)
    if a>=100: return str(int(round(v)))
    if a>=10: return f'{v:.1f}'
    return f'{v:.2f}'
def pct(v): return f'{round(100*float(v))} %'
def rows(name): return list(csv.DictReader(open(R+name)))
out={}
# legs
t=['| legs | method | RMSE (m) | median (m) | p90 (m) | success | solve/leg (ms) | CRB RMS (m) |','|---|---|---|---|---|---|---|---|']
for r in rows('legs.csv'):
    if r['legs'] in ('1','5','10'):
        t.append(f"| {r['legs']} | {r['method']} | {f(r['rmse_m'])} | {f(r['median_m'])} | {f(r['p90_m'])} | {pct(r['success_rate'])} | {f(r['mean_solve_ms'])} | {f(r['crb_rms_m'])} |")
out['legs']=t
t=['| reading | SNR (dB) | σ told (dB) | method | RMSE (m) | median (m) | p90 (m) | success | solve/leg (ms) | CRB RMS (m) |','|---|---|---|---|---|---|---|---|---|---|']
for r in rows('snr.csv'):
    t.append(f"| {r['reading']} | {r['snr_db']} | {f(r['estimator_sigma_db'])} | {r['method']} | {f(r['rmse_m'])} | {f(r['median_m'])} | {f(r['p90_m'])} | {pct(r['success_rate'])} | {f(r['mean_solve_ms'])} | {f(r['crb_rms_m'])} |")
out['snr']=t
t=['| noise | σ (dB) | start | legs | method | RMSE (m) | median (m) | p90 (m) | success | solve/leg (ms) | CRB RMS (m) |','|---|---|---|---|---|---|---|---|---|---|---|']
for r in rows('sigma.csv'):
    t.append(f"| {r['noise']} | {r['sigma_db']} | {r['start']} | {r['legs']} | {r['method']} | {f(r['rmse_m'])} | {f(r['median_m'])} | {f(r['p90_m'])} | {pct(r['success_rate'])} | {f(r['mean_solve_ms'])} | {f(r['crb_rms_m'])} |")
out['sigma']=t
t=['| noise | σ (dB) | legs | method | median (m) | p90 (m) | success | mean legs flown | mean distance (m) | ellipse coverage | CRB median (m) |','|---|---|---|---|---|---|---|---|---|---|---|']
for r in rows('planning.csv'):
    t.append(f"| {r['noise']} | {r['sigma_db']} | {r['legs']} | {r['method']} | {f(r['median_m'])} | {f(r['p90_m'])} | {pct(r['success_rate'])} | {float(r['mean_legs_flown']):.1f} | {round(float(r['mean_distance_m']))} | {pct(r['coverage'])} | {f(r['crb_median_m'])} |")
out['planning']=t
t=['| noise | σ (dB) | ideal flight (m) | CRB RMS (m) | median error of a circular Gaussian with that RMS (m) |','|---|---|---|---|---|']
for r in rows('planning_bounds.csv'):
    t.append(f"| {r['noise']} | {r['sigma_db']} | {r['flight_m']} | {f(r['crb_rms_m'])} | {f(r['gaussian_median_m'])} |")
out['bounds']=t
p=os.path.join(HERE,'RESULTS.md')
s=open(p).read().split('\n')
headers={'legs':'| legs | method |','snr':'| reading | SNR','sigma':'| noise | σ (dB) | start','planning':'| noise | σ (dB) | legs | method | median','bounds':'| noise | σ (dB) | ideal flight'}
res=[];i=0
while i<len(s):
    line=s[i]
    key=next((k for k,h in headers.items() if line.startswith(h)),None)
    if key:
        res.extend(out[key]); i+=1
        while i<len(s) and s[i].startswith('|'): i+=1
        continue
    res.append(line); i+=1
open(p,'w').write('\n'.join(res))
print('ok')
