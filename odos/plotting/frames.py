"""The TF tree as a picture (``odos tf tree --png``), in place of view_frames."""

from __future__ import annotations

from collections import defaultdict

from .figures import pyplot, use_agg


def draw_frame_tree(rows, out: str) -> None:
    """A layered drawing of the tree, like view_frames' PDF (matplotlib; no Graphviz needed).
    ``rows``: (child, parent, static, rate Hz, age s) per frame."""
    use_agg()
    plt = pyplot()
    children = defaultdict(list)
    parents = {c: p for c, p, *_ in rows}
    for c, p, *_ in rows:
        children[p].append(c)
    roots = sorted({p for p in parents.values() if p not in parents})
    pos, labels = {}, {c: ("static" if s else f"{r:.0f} Hz") for c, _, s, r, _ in rows}
    x_next = [0]

    def place(node, depth):
        kids = sorted(children.get(node, []))
        for k in kids:
            place(k, depth + 1)
        if kids:
            pos[node] = (sum(pos[k][0] for k in kids) / len(kids), -depth)
        else:
            pos[node] = (x_next[0], -depth)
            x_next[0] += 1

    for r in roots:
        place(r, 0)
    width = max(x_next[0], 2)
    depth = -min(y for _, y in pos.values()) + 1
    fig, ax = plt.subplots(figsize=(max(6, width * 1.9), max(3, depth * 1.1)))
    for c, p in parents.items():
        (x0, y0), (x1, y1) = pos[p], pos[c]
        ax.annotate(
            "",
            xy=(x1, y1 + 0.18),
            xytext=(x0, y0 - 0.18),
            arrowprops=dict(arrowstyle="->", color="grey"),
        )
        ax.text((x0 + x1) / 2, (y0 + y1) / 2, labels[c], fontsize=7, color="tab:blue", ha="center")
    for node, (x, y) in pos.items():
        ax.text(
            x,
            y,
            node,
            ha="center",
            va="center",
            fontsize=8,
            bbox=dict(boxstyle="round", fc="lightyellow", ec="black"),
        )
    ax.set_xlim(-1, width)
    ax.set_ylim(-depth, 1)
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
