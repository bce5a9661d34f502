import ast, sys, pathlib, collections
root = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else ".")
mods = {}
for p in sorted((root/"offbench").rglob("*.py")):
    name = ".".join(p.relative_to(root).with_suffix("").parts)
    if name.endswith(".__init__"): name = name[:-9]
    mods[name] = p
fl_all = fl_own = 0; lines = collections.Counter(); nmods = collections.Counter(); longest = []
graph = collections.defaultdict(set)
for name, p in mods.items():
    src = p.read_text(); tree = ast.parse(src)
    pkg = name.split(".")[1] if name.count(".") >= 1 else "(top)"
    if p.name != "__init__.py" and name.count(".") == 1: pkg = "(top)"
    lines[pkg] += len(src.splitlines()); nmods[pkg] += 1
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            longest.append((node.end_lineno - node.lineno + 1, f"{name}.{node.name}"))
            for sub in ast.walk(node):
                if isinstance(sub, (ast.Import, ast.ImportFrom)):
                    fl_all += 1
                    m = sub.module if isinstance(sub, ast.ImportFrom) else sub.names[0].name
                    if isinstance(sub, ast.ImportFrom) and sub.level: m = "offbench"
                    if m and m.startswith("offbench"): fl_own += 1
    for sub in tree.body:
        if isinstance(sub, ast.ImportFrom) and sub.module and sub.module.startswith("offbench"):
            tgt = sub.module
            for a in sub.names:
                full = f"{tgt}.{a.name}"
                graph[name].add(full if full in mods else tgt)
        elif isinstance(sub, ast.Import):
            for a in sub.names:
                if a.name.startswith("offbench"): graph[name].add(a.name)
print("modules", len(mods), "lines", sum(lines.values()))
for k in sorted(lines): print(f"  {k}: {nmods[k]}/{lines[k]}")
print("function-level imports", fl_all, "of offbench", fl_own)
longest.sort(reverse=True); print("longest", longest[:6]); print("over 80:", [x for x in longest if x[0] > 80])
# SCC
index = {}; low = {}; st = []; on = set(); sccs = []; c = [0]
sys.setrecursionlimit(10000)
def strong(v):
    index[v] = low[v] = c[0]; c[0] += 1; st.append(v); on.add(v)
    for w in graph.get(v, ()):
        if w not in mods: continue
        if w not in index: strong(w); low[v] = min(low[v], low[w])
        elif w in on: low[v] = min(low[v], index[w])
    if low[v] == index[v]:
        comp = []
        while True:
            w = st.pop(); on.discard(w); comp.append(w)
            if w == v: break
        if len(comp) > 1: sccs.append(comp)
for v in mods:
    if v not in index: strong(v)
print("cycles", sccs)
