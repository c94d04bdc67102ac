#!/usr/bin/env python3
# Markdown tables (docs/benchmarks.md, "Relative reward calibration") from the JSON lines that
# build/bench/calibration_bench --out FILE writes: python3 bench/calibration_table.py FILE
import json, sys, math, collections
rows=[json.loads(l) for l in open(sys.argv[1])]
def rel(d,k,tau):
    for r in d['relative']:
        if r['k']==k and abs(r['tau']-tau)<1e-6: return r
def f(v): return 'flat' if v is None else '%.2f'%v
def pm(r): return '%s (%d/%d)'%(f(r['rho']),r['plus'],r['minus'])
tasks=list(dict.fromkeys(d['task'] for d in rows)); variants=list(dict.fromkeys(d['variant'] for d in rows))
print('| task | variant | seed | acc abs | acc rel | rho rel k=1 (+/-) | rho rel k=16 (+/-) | rho rel k=16 tau .7 | rho abs |')
print('|---|---|---|---|---|---|---|---|---|')
for t in tasks:
  for v in variants:
    ds=[d for d in rows if d['task']==t and d['variant']==v]
    for d in ds:
      print('| %s | %s | %d | %.2f | %.2f | %s | %s | %s | %s |'%(t,v,d['seed'],d['accuracy_absolute'],d['accuracy_relative'],pm(rel(d,1,.52)),pm(rel(d,16,.52)),pm(rel(d,16,.7)),f(d['rho_absolute'])))
    def mean(xs):
      xs=[x for x in xs if x is not None]; return sum(xs)/len(xs) if xs else None
    def rmean(xs):  # rho: a flat curve has none; the mean is over the others, flats counted
      flats=sum(x is None for x in xs); m=mean(xs)
      return 'flat' if m is None else ('%.2f'%m + (' (%d flat)'%flats if flats else ''))
    if ds:
      print('| %s | **%s mean** | | %.2f | %.2f | %s | %s | %s | %s |'%(t,v,mean([d['accuracy_absolute'] for d in ds]),mean([d['accuracy_relative'] for d in ds]),rmean([rel(d,1,.52)['rho'] for d in ds]),rmean([rel(d,16,.52)['rho'] for d in ds]),rmean([rel(d,16,.7)['rho'] for d in ds]),rmean([d['rho_absolute'] for d in ds])))
print()
print('tau sweep, mean rho over seeds (k=1 | k=16); each * is one seed whose curve was flat:')
taus=[.52,.6,.7,.8,.9]
print('| task | variant | '+' | '.join('k1 %.2f'%x for x in taus)+' | '+' | '.join('k16 %.2f'%x for x in taus)+' |')
print('|---|---|'+'---|'*10)
for t in tasks:
  for v in variants:
    ds=[d for d in rows if d['task']==t and d['variant']==v]
    if not ds: continue
    def m(k,tau):
      xs=[rel(d,k,tau)['rho'] for d in ds]; flats=sum(x is None for x in xs)
      xs=[x for x in xs if x is not None]
      return ('%.2f'%(sum(xs)/len(xs)) + ('*' * flats)) if xs else 'flat'
    print('| %s | %s | '%(t,v)+' | '.join(m(1,x) for x in taus)+' | '+' | '.join(m(16,x) for x in taus)+' |')
