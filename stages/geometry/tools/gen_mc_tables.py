"""Generate the marching-cubes case tables (`src/marching_cubes/tables.rs`).

How the tables are made (own code, no table is copied from anywhere):

1. Topology from the MC33 case analysis (Chernyaev 1995, Lewiner et al. 2003), computed per
   cube configuration in `mc33_topology.py`: on every cube face the zero crossings are joined by
   segments; an ambiguous face (diagonal corners of equal sign) is joined one way or the other
   by a face decision; the segments close into oriented cycles (outward winding: the inside,
   `value > level`, lies behind the surface). When two corners of equal sign on a body
   diagonal are not connected over the boundary, the interior decides whether a tube (tunnel)
   joins the cycles around them.
2. One tiling per (configuration, face decisions, tunnel): a disk per cycle, a tube for a
   tunnel; large polygons are fanned around a cube-center vertex (index 12).
3. scikit-image's `measure.marching_cubes(method='lewiner')` is used as a black-box oracle on
   single-cube volumes: for every key the oracle's triangles are compared with the tiling of
   step 2 on random and binary cubes. Where the oracle's triangulation of the same cycles
   differs (Lewiner's hand-made diagonal choices), the oracle's diagonal choice is taken, so
   that areas agree; the topology (cycles, tunnels, center vertex) always comes from step 1.
   The reference edge of the interior test is chosen per key the same way: among the candidate
   planes, the one whose decisions agree with the oracle (binary ties first).

Run: python3 gen_mc_tables.py 40 200 && python3 emit_mc_tables.py > ../src/marching_cubes/tables.rs
(needs numpy and scikit-image; writes the intermediate mc_tables.json)
"""
import sys, json
import numpy as np
import skimage.measure as skm
from collections import Counter, defaultdict
import mc33_topology as T

f32 = np.float32
EPS = f32(1.1920929e-07)
C = T.C
E = T.E

def cube(vals):
    v = np.zeros((2, 2, 2), np.float32)
    for i, (x, y, z) in enumerate(C.astype(int)):
        v[x, y, z] = vals[i]
    return v

def oracle(vals):
    """Oracle triangles as tuples of edge ids (12 = center), wound outward."""
    try:
        vs, fs, _, _ = skm.marching_cubes(cube(vals), 0.0, method='lewiner')
    except (RuntimeError, ValueError):
        return []
    ids = []
    for p in vs:
        on = [k for k in range(3) if 1e-6 < p[k] < 1 - 1e-6]
        if len(on) != 1:
            ids.append(12); continue
        a = [int(round(p[k])) if k != on[0] else 0 for k in range(3)]
        b = list(a); b[on[0]] = 1
        ia = int(np.where((C == a).all(1))[0][0]); ib = int(np.where((C == b).all(1))[0][0])
        ids.append(T.EI[frozenset((ia, ib))])
    return [tuple(ids[i] for i in f[::-1]) for f in fs]

def canon(t):
    i = t.index(min(t)); return t[i:] + t[:i]

# ---- runtime decisions (mirrored in Rust) ----
def face_bits(cfg, v):
    bits = 0
    for k, fi in enumerate(T.ambiguous_faces(cfg)):
        a, b, c, d = [f32(v[i]) for i in T.FACES[fi]]
        dd = f32(a * c) - f32(b * d)
        j = abs(dd) < EPS or a * dd > 0
        bits |= int(j) << k
    return bits

def plane_conn(At, Bt, Ct, Dt):
    t = (At >= 0) + 2 * (Bt >= 0) + 4 * (Ct >= 0) + 8 * (Dt >= 0)
    if t in (7, 11, 13, 14, 15): return True
    if t == 5: return not (At * Ct - Bt * Dt < EPS)
    if t == 10: return not (At * Ct - Bt * Dt >= EPS)
    return False

AXIS_EDGES = {0: [(0, 1), (3, 2), (7, 6), (4, 5)], 1: [(0, 3), (1, 2), (5, 6), (4, 7)], 2: [(0, 4), (1, 5), (2, 6), (3, 7)]}

def test_axis(v, axis):
    """Positive corners connected on the section of maximal saddle along `axis`."""
    (a0, a1), (b0, b1), (c0, c1), (d0, d1) = AXIS_EDGES[axis]
    v = [f32(x) for x in v]
    a = (v[a1] - v[a0]) * (v[c1] - v[c0]) - (v[b1] - v[b0]) * (v[d1] - v[d0])
    b = v[c0] * (v[a1] - v[a0]) + v[a0] * (v[c1] - v[c0]) - v[d0] * (v[b1] - v[b0]) - v[b0] * (v[d1] - v[d0])
    if a == 0: return False
    t = -b / (2 * a)
    if t < 0 or t > 1: return False
    return plane_conn(v[a0] + (v[a1] - v[a0]) * t, v[b0] + (v[b1] - v[b0]) * t,
                      v[c0] + (v[c1] - v[c0]) * t, v[d0] + (v[d1] - v[d0]) * t)

def edge_square(e):
    """The four edges parallel to e, cyclic around the section, starting with e (as corner pairs)."""
    p, q = E[e]
    ax = int(np.argmax(np.abs(C[q] - C[p])))
    for k, pairs in AXIS_EDGES.items():
        if k == ax:
            i = [set(x) for x in pairs].index({p, q})
            ps = pairs[i:] + pairs[:i]
            # orient each pair like e (same start side)
            out = []
            for (x, y) in ps:
                out.append((x, y) if C[x][ax] == C[p][ax] else (y, x))
            return out

def test_edge(v, e):
    v = [f32(x) for x in v]
    sq = edge_square(e)
    p, q = sq[0]
    t = v[p] / (v[p] - v[q])
    vals = [f32(0)] + [v[x] + (v[y] - v[x]) * t for x, y in sq[1:]]
    return plane_conn(*vals)

def run_test(code, v):
    return test_axis(v, code) if code < 3 else test_edge(v, code - 3)

# ---- own tilings ----
def fan(cyc):
    return [(cyc[0], cyc[i], cyc[i + 1]) for i in range(1, len(cyc) - 1)]

def center_fan(cyc):
    return [(cyc[i], cyc[(i + 1) % len(cyc)], 12) for i in range(len(cyc))]

def tube(P, Q):
    """Strip between two oppositely oriented cycles: P and Q run in opposite directions along it."""
    # pick Q's start nearest to P[0]
    pm = [T.emid(e) for e in P]; qm = [T.emid(e) for e in Q]
    j0 = min(range(len(Q)), key=lambda j: np.linalg.norm(qm[j] - pm[0]))
    Qr = Q[j0:] + Q[:j0]
    Qr = [Qr[0]] + Qr[1:][::-1]  # walk Q backwards to follow P
    i = j = 0; tris = []
    m, n = len(P), len(Qr)
    while i < m or j < n:
        pi, pn = P[i % m], P[(i + 1) % m]
        qj, qn = Qr[j % n], Qr[(j + 1) % n]
        adv_p = j >= n or (i < m and np.linalg.norm(T.emid(pn) - T.emid(qj)) <= np.linalg.norm(T.emid(qn) - T.emid(pi)))
        if adv_p:
            tris.append((pi, pn, qj)); i += 1
        else:
            tris.append((pi, qn, qj)); j += 1
    return tris

def own_tiling(cfg, fb, tunnel):
    cyc = T.cycles(cfg, fb)
    pair = interior_pair_cycles(cfg, fb, cyc)
    tris = []
    used = set()
    if tunnel and pair is not None:
        a, b = pair
        tris += tube(cyc[a], cyc[b]); used = {a, b}
    for k, cy in enumerate(cyc):
        if k in used: continue
        tris += center_fan(cy) if len(cy) >= 8 else fan(cy)
    return tris

def interior_pair_cycles(cfg, fb, cyc):
    """The two cycles a tunnel would join, or None."""
    pairs = T.interior_pairs(cfg, fb)
    if not pairs: return None
    comp = T.components(cfg, fb)
    a, b = pairs[0]
    def around(corner):
        for k, cy in enumerate(cyc):
            for e in cy:
                if corner in E[e] or any(comp[x] == comp[corner] for x in E[e]):
                    return k
    ka, kb = around(a), around(b)
    if ka == kb: return None
    return (ka, kb)

# ---- checks of an oracle tiling against the topology ----
def boundary(tris):
    cnt = Counter()
    for t in tris:
        for i in range(3):
            cnt[(t[i], t[(i + 1) % 3])] += 1
    return {e for e, n in cnt.items() if n >= 1 and cnt.get((e[1], e[0]), 0) == 0}

def pieces(tris):
    parent = {}
    def f(x):
        parent.setdefault(x, x)
        while parent[x] != x: x = parent[x]
        return x
    for t in tris:
        for x in t[1:]:
            parent[f(x)] = f(t[0])
    return len({f(x) for t in tris for x in t})

def fits(cfg, fb, tunnel, tris):
    segs = set(T.segments(cfg, fb))
    if boundary(tris) != segs: return False
    ncy = len(T.cycles(cfg, fb))
    return pieces(tris) == ncy - (1 if tunnel else 0)

def main():
    rng = np.random.default_rng(20031)
    nsamples = int(sys.argv[1]) if len(sys.argv) > 1 else 40
    # configurations with an interior ambiguity get more samples to pick the interior test
    nsamples_interior = int(sys.argv[2]) if len(sys.argv) > 2 else 200
    entries = {}     # (cfg, fb, tunnel) -> tiling
    tests = {}       # (cfg, fb) -> (code, invert) for interior ambiguity
    stats = Counter()
    for cfg in range(256):
        amb = T.ambiguous_faces(cfg)
        s = [cfg >> i & 1 for i in range(8)]
        samples = []
        if 0 < cfg < 255:
            binv = np.array([0.5 if x else -0.5 for x in s], np.float32)
            samples.append((binv, True))
            has_interior = any(T.interior_pairs(cfg, fb) for fb in range(1 << len(amb)))
            for _ in range(nsamples_interior if has_interior else nsamples):
                mag = rng.uniform(0.02, 1, 8).astype(np.float32)
                samples.append((np.where(s, mag, -mag).astype(np.float32), False))
        obs = defaultdict(list)  # (fb) -> [(v, is_binary, oracle tiling)]
        for v, isb in samples:
            obs[face_bits(cfg, v)].append((v, isb, oracle(v)))
        for fb in range(1 << len(amb)):
            cyc = T.cycles(cfg, fb)
            ip = interior_pair_cycles(cfg, fb, cyc) if cyc else None
            seen = obs.get(fb, [])
            if ip is not None:
                sign_neg = s[T.interior_pairs(cfg, fb)[0][0]] == 0
                # oracle tunnel per sample, as far as the sample fits the topology
                lab = []
                for v, isb, tr in seen:
                    if fits(cfg, fb, True, tr): lab.append((v, isb, True))
                    elif fits(cfg, fb, False, tr): lab.append((v, isb, False))
                best = None
                for code in list(range(3)) + [3 + e for e in range(12) if s[E[e][0]] != s[E[e][1]]]:
                    ok_bin = all((run_test(code, v) ^ sign_neg) == tn for v, isb, tn in lab if isb)
                    agree = sum((run_test(code, v) ^ sign_neg) == tn for v, isb, tn in lab if not isb)
                    score = (ok_bin, agree)
                    if best is None or score > best[0]: best = (score, code)
                tests[(cfg, fb)] = (best[1], sign_neg)
                nlab = sum(1 for x in lab if not x[1])
                stats['interior keys'] += 1
                stats['interior samples'] += nlab
                stats['interior agree'] += best[0][1]
                if not best[0][0]: stats['interior binary mismatch'] += 1
            for tunnel in ([False, True] if ip is not None else [False]):
                cand = Counter(tuple(sorted(canon(t) for t in tr)) for v, isb, tr in seen if tr and fits(cfg, fb, tunnel, tr))
                own = own_tiling(cfg, fb, tunnel)
                if cand:
                    tiling = list(cand.most_common(1)[0][0])
                    stats['from oracle diagonals'] += 1
                    if len(cand) > 1: stats['inconsistent oracle keys'] += 1
                    if sorted(canon(t) for t in own) == sorted(tiling): stats['own == oracle'] += 1
                else:
                    tiling = own
                    if cyc: stats['own only'] += 1
                entries[(cfg, fb, tunnel)] = tiling
        # binary check: the key chosen at runtime gives the oracle's tiling
        if 0 < cfg < 255:
            v, isb, tr = obs[face_bits(cfg, samples[0][0])][0] if False else (samples[0][0], True, oracle(samples[0][0]))
            fb = face_bits(cfg, v)
            tn = False
            if (cfg, fb) in tests:
                code, neg = tests[(cfg, fb)]
                tn = run_test(code, v) ^ neg
            got = sorted(canon(t) for t in entries[(cfg, fb, tn)])
            if got != sorted(canon(t) for t in tr):
                stats['binary config mismatch'] += 1
                print('binary mismatch', cfg, fb, tn, got, sorted(canon(t) for t in tr), file=sys.stderr)
    print(json.dumps({k: int(v) for k, v in stats.items()}), file=sys.stderr)
    json.dump({'entries': {f'{c},{f},{int(t)}': v for (c, f, t), v in entries.items()},
               'tests': {f'{c},{f}': v for (c, f), v in tests.items()},
               'ambiguous': [T.ambiguous_faces(c) for c in range(256)]},
              open('mc_tables.json', 'w'))

if __name__ == '__main__':
    main()
