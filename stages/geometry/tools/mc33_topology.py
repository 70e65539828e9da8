"""Topology-driven MC33 tiling generator (own code)."""
import numpy as np
C=np.array([(0,0,0),(1,0,0),(1,1,0),(0,1,0),(0,0,1),(1,0,1),(1,1,1),(0,1,1)],float)
E=[(0,1),(1,2),(2,3),(3,0),(4,5),(5,6),(6,7),(7,4),(0,4),(1,5),(2,6),(3,7)]
EI={frozenset(e):i for i,e in enumerate(E)}
# faces: cyclic corner quads
FACES=[(0,1,5,4),(1,2,6,5),(2,3,7,6),(3,0,4,7),(0,3,2,1),(4,5,6,7)]
DIAG=[(0,6),(1,7),(2,4),(3,5)]
def fnormal(f):
    c=C[list(f)].mean(0); return np.sign(c-0.5)*(np.abs(c-0.5)>0.25)
def emid(e): a,b=E[e]; return (C[a]+C[b])/2
def ambiguous_faces(cfg):
    s=[cfg>>i&1 for i in range(8)]
    return [fi for fi,(a,b,c,d) in enumerate(FACES) if s[a]==s[c]!=s[b]==s[d]]
def segments(cfg,fbits):
    s=[cfg>>i&1 for i in range(8)]
    amb=ambiguous_faces(cfg)
    segs=[]
    for fi,q in enumerate(FACES):
        n=fnormal(q)
        fe=[EI[frozenset((q[i],q[(i+1)%4]))] for i in range(4)]
        cr=[e for e in fe if s[E[e][0]]!=s[E[e][1]]]
        pairs=[]
        if len(cr)==2:
            pos=[c for c in q if s[c]][0]
            pairs.append((cr[0],cr[1],pos,1))
        elif len(cr)==4:
            joined=(fbits>>amb.index(fi))&1
            cut_sign=0 if joined else 1
            for c in q:
                if s[c]==cut_sign:
                    es=[e for e in fe if c in E[e]]
                    pairs.append((es[0],es[1],c,1 if s[c] else -1))
        for a,b,ref,sg in pairs:
            p=emid(a); d=emid(b)-p
            if np.dot(np.cross(d,n),C[ref]-p)*sg<0: a,b=b,a
            segs.append((a,b))
    return segs
def cycles(cfg,fbits):
    nxt={a:b for a,b in segments(cfg,fbits)}
    out=[];seen=set()
    for st in sorted(nxt):
        if st in seen: continue
        cyc=[st];seen.add(st);e=nxt[st]
        while e!=st: cyc.append(e);seen.add(e);e=nxt[e]
        out.append(cyc)
    return out
def find(p,x):
    while p[x]!=x: x=p[x]
    return x
def components(cfg,fbits):
    s=[cfg>>i&1 for i in range(8)]
    p=list(range(8))
    def un(a,b): p[find(p,a)]=find(p,b)
    for a,b in E:
        if s[a]==s[b]: un(a,b)
    for k,fi in enumerate(ambiguous_faces(cfg)):
        a,b,c,d=FACES[fi]
        joined=fbits>>k&1
        if s[a]==joined: un(a,c)
        else: un(b,d)
    return [find(p,i) for i in range(8)]
def interior_pairs(cfg,fbits):
    s=[cfg>>i&1 for i in range(8)]
    comp=components(cfg,fbits)
    return [(a,b) for a,b in DIAG if s[a]==s[b] and comp[a]!=comp[b]]
