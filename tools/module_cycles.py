"""Circles among the modules of each crate: which modules name each other through `crate::`,
`super::` or a sibling's path, and the strongly connected groups of that graph (Tarjan). A group
of more than one module is a circle: none of its modules can be read, tested or moved without
the others.

    python3 tools/module_cycles.py            # every crate under crates/
    python3 tools/module_cycles.py occ-train  # one crate

A module is a file (`src/a/b.rs` or `src/a/b/mod.rs` is `a::b`); an edge a -> b means the text
of a names a path whose longest module prefix is b (`crate::b::X`, `super::X` resolved, `self::`,
or `child::X` for a child module of a): a `mod.rs` naming its child and the child naming an
item of the `mod.rs` is a circle of two files. Comments and string literals are skipped. Tests inside a file
(`#[cfg(test)] mod tests`) count as the file: a test that needs a sibling is a dependency too.
Exit status 1 when a circle is found.
"""
import os
import re
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..'))


def module_name(src, path):
    rel = os.path.relpath(path, src)[:-3].split(os.sep)
    if rel[-1] == 'mod':
        rel = rel[:-1]
    if rel in (['lib'], ['main']):
        return ''
    return '::'.join(rel)


def strip(text):
    text = re.sub(r'//[^\n]*', '', text)
    text = re.sub(r'/\*.*?\*/', '', text, flags=re.S)
    text = re.sub(r'(?<!\w)r(#+)"(?:.|\n)*?"\1', '""', text)  # raw strings r#"..."#
    text = re.sub(r'(?<!\w)r"[^"]*"', '""', text)  # raw strings r"..."
    text = re.sub(r"'(?:\\.|[^'\\])'", "' '", text)  # char literals such as '"'
    return re.sub(r'"(?:\\[\s\S]|[^"\\])*"', '""', text)


def crate_graph(crate_dir):
    src = os.path.join(crate_dir, 'src')
    mods = {}
    for dirpath, _, files in os.walk(src):
        for f in files:
            if f.endswith('.rs'):
                p = os.path.join(dirpath, f)
                mods[module_name(src, p)] = strip(open(p, encoding='utf-8').read())
    names = set(mods)
    edges = {m: set() for m in names}

    def resolve(parts):
        # the longest prefix of parts that names a module
        for n in range(len(parts), 0, -1):
            cand = '::'.join(parts[:n])
            if cand in names:
                return cand
        return None

    def add(m, target):
        if target is not None and target != m:
            edges[m].add(target)

    for m, text in mods.items():
        here = m.split('::') if m else []
        for match in re.finditer(r'(?<![\w:])(crate|super|self|\w+)((?:::\w+)+)', text):
            head, tail = match.group(1), match.group(2).split('::')[1:]
            if head == 'crate':
                base = []
            elif head == 'super':
                base = here[:-1]
                while tail and tail[0] == 'super':
                    base, tail = base[:-1], tail[1:]
            elif head == 'self':
                base = here
            elif '::'.join(here + [head]) in names:
                base, tail = here, [head] + tail  # a child module, named relatively
            else:
                continue
            add(m, resolve(base + tail))
        # `use` groups: crate::{a, b::c} and self::{a, b} / child::{...}
        for match in re.finditer(r'\buse\s+(crate|self|super)::\{([^;]*)\};', text):
            base = {'crate': [], 'self': here, 'super': here[:-1]}[match.group(1)]
            for item in re.findall(r'(\w+(?:::\w+)*)', match.group(2)):
                add(m, resolve(base + item.split('::')))
    return edges


def tarjan(edges):
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            out.append(sorted(group))

    sys.setrecursionlimit(10000)
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return [g for g in out if len(g) > 1]


def main():
    crates_dir = os.path.join(ROOT, 'crates')
    wanted = sys.argv[1:] or sorted(os.listdir(crates_dir))
    found = False
    for c in wanted:
        d = os.path.join(crates_dir, c)
        if not os.path.isdir(os.path.join(d, 'src')):
            continue
        edges = crate_graph(d)
        groups = tarjan(edges)
        for g in groups:
            found = True
            inside = sorted((a, b) for a in g for b in edges[a] if b in g)
            print(f'{c}: a circle of {len(g)} modules: {", ".join(g)}')
            for a, b in inside:
                print(f'    {a} -> {b}')
        if not groups:
            print(f'{c}: no circle ({len(edges)} modules)')
    sys.exit(1 if found else 0)


if __name__ == '__main__':
    main()
