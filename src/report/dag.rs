//! The pipeline's graph as an inline SVG, laid out here (no graphviz), in the manner of
//! Sugiyama: stages in columns by topological rank (the longest path from a stage without
//! inputs); an edge that spans several columns passes through a virtual point in each column
//! between, so that it runs between the stages there rather than through them; stages and
//! virtual points are ordered within a column by the barycenter of their neighbors (four sweeps,
//! ties kept in plan order); edges are curves from a producer's right side to a consumer's left
//! side. A column of more than [`PER_COLUMN`] entries (a wide fan-out) wraps into several. Each
//! node links to its stage's section and is colored by its state.

use std::fmt::Write;

use super::html::{escape, stage_id};
use super::State;

/// Most entries stacked in one column before it wraps.
pub const PER_COLUMN: usize = 30;
const NODE_HEIGHT: f64 = 40.0;
/// The room a virtual point takes in its column.
const VIRTUAL_HEIGHT: f64 = 12.0;
const V_GAP: f64 = 14.0;
const H_GAP: f64 = 46.0;
const WRAP_GAP: f64 = 18.0;
const MARGIN: f64 = 12.0;
/// Approximate width of a character of the node labels (13 px sans-serif).
const CHAR_WIDTH: f64 = 7.4;
const MAX_LABEL: usize = 32;

/// A node to draw.
pub struct Node<'a> {
    pub name: &'a str,
    pub kind: &'a str,
    pub state: State,
}

/// Where everything goes.
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    /// Each node's top-left corner; all nodes share one size.
    pub positions: Vec<(f64, f64)>,
    pub node: (f64, f64),
    pub size: (f64, f64),
    /// Each node's rank (column group).
    pub ranks: Vec<usize>,
    /// Per edge (in the order given), the points it passes through from the producer's right
    /// side to the consumer's left side.
    pub routes: Vec<Vec<(f64, f64)>>,
}

/// Lays out `n` nodes (in topological order, as the plan has them) with `edges` (producer,
/// consumer); `longest` is the longest label in characters.
pub fn layout(n: usize, edges: &[(usize, usize)], longest: usize) -> Layout {
    let mut producers: Vec<Vec<usize>> = vec![Vec::new(); n];
    for &(from, to) in edges {
        producers[to].push(from);
    }
    // Plan order is topological, so one pass gives every longest path.
    let mut ranks = vec![0usize; n];
    for i in 0..n {
        ranks[i] = producers[i].iter().map(|&p| ranks[p] + 1).max().unwrap_or(0);
    }
    // Entries 0..n are the nodes; each long edge adds a virtual entry per column it crosses.
    let mut rank_of = ranks.clone();
    let mut chains: Vec<Vec<usize>> = Vec::with_capacity(edges.len());
    let mut up: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut down: Vec<Vec<usize>> = vec![Vec::new(); n];
    for &(from, to) in edges {
        let mut chain = vec![from];
        for r in ranks[from] + 1..ranks[to] {
            rank_of.push(r);
            up.push(Vec::new());
            down.push(Vec::new());
            chain.push(rank_of.len() - 1);
        }
        chain.push(to);
        for pair in chain.windows(2) {
            down[pair[0]].push(pair[1]);
            up[pair[1]].push(pair[0]);
        }
        chains.push(chain);
    }
    let entries = rank_of.len();
    let rank_count = rank_of.iter().max().map_or(0, |r| r + 1);
    let mut columns: Vec<Vec<usize>> = vec![Vec::new(); rank_count];
    for (e, &r) in rank_of.iter().enumerate() {
        columns[r].push(e);
    }
    order_columns(&mut columns, &up, &down, entries);

    let width = (longest.min(MAX_LABEL) as f64 * CHAR_WIDTH + 24.0).max(110.0);
    let height = |e: usize| if e < n { NODE_HEIGHT } else { VIRTUAL_HEIGHT };
    let span = |chunk: &[usize]| {
        chunk.iter().map(|&e| height(e)).sum::<f64>() + chunk.len().saturating_sub(1) as f64 * V_GAP
    };
    let tallest = columns.iter().flat_map(|c| c.chunks(PER_COLUMN)).map(span).fold(0.0, f64::max);
    // Each entry's top-left corner and the x range of its column.
    let mut corner = vec![(0.0, 0.0); entries];
    let mut x = MARGIN;
    for column in &columns {
        for (w, chunk) in column.chunks(PER_COLUMN).enumerate() {
            if w > 0 {
                x += width + WRAP_GAP;
            }
            // Short columns are centered against the tallest.
            let mut y = MARGIN + (tallest - span(chunk)) / 2.0;
            for &e in chunk {
                corner[e] = (x, y);
                y += height(e) + V_GAP;
            }
        }
        x += width + H_GAP;
    }
    let size = if n == 0 {
        (2.0 * MARGIN, 2.0 * MARGIN)
    } else {
        (x - H_GAP + MARGIN, tallest + 2.0 * MARGIN)
    };
    let routes = chains
        .iter()
        .map(|chain| {
            let mut points = Vec::with_capacity(2 * chain.len());
            let (fx, fy) = corner[chain[0]];
            points.push((fx + width, fy + NODE_HEIGHT / 2.0));
            for &v in &chain[1..chain.len() - 1] {
                let (vx, vy) = corner[v];
                let mid = vy + VIRTUAL_HEIGHT / 2.0;
                points.push((vx, mid));
                points.push((vx + width, mid));
            }
            let (tx, ty) = corner[chain[chain.len() - 1]];
            points.push((tx, ty + NODE_HEIGHT / 2.0));
            points
        })
        .collect();
    Layout { positions: corner[..n].to_vec(), node: (width, NODE_HEIGHT), size, ranks, routes }
}

/// Orders each column by the barycenter of the entries' neighbors in the column before (sweeps
/// down) or after (sweeps up), keeping ties in their current order.
fn order_columns(
    columns: &mut [Vec<usize>],
    up: &[Vec<usize>],
    down: &[Vec<usize>],
    entries: usize,
) {
    let mut order = vec![0.0f64; entries];
    for column in columns.iter() {
        for (pos, &e) in column.iter().enumerate() {
            order[e] = pos as f64;
        }
    }
    let ranks = columns.len();
    for sweep in 0..4 {
        let downward = sweep % 2 == 0;
        let range: Vec<usize> = if downward {
            (1..ranks).collect()
        } else {
            (0..ranks.saturating_sub(1)).rev().collect()
        };
        for r in range {
            let key = |e: usize| {
                let neighbors = if downward { &up[e] } else { &down[e] };
                if neighbors.is_empty() {
                    order[e]
                } else {
                    neighbors.iter().map(|&j| order[j]).sum::<f64>() / neighbors.len() as f64
                }
            };
            let mut keyed: Vec<(f64, usize)> = columns[r].iter().map(|&e| (key(e), e)).collect();
            keyed.sort_by(|a, b| a.0.total_cmp(&b.0));
            columns[r] = keyed.into_iter().map(|(_, e)| e).collect();
            for (pos, &e) in columns[r].iter().enumerate() {
                order[e] = pos as f64;
            }
        }
    }
}

/// The SVG of `nodes` and `edges`; each node links to its stage's section.
pub fn svg(nodes: &[Node<'_>], edges: &[(usize, usize)]) -> String {
    let longest = nodes.iter().map(|n| n.name.chars().count().max(n.kind.chars().count())).max();
    let l = layout(nodes.len(), edges, longest.unwrap_or(0));
    let (w, h) = l.node;
    let mut out = String::new();
    // Up to twice the page's width the graph shrinks to fit; a larger one scrolls.
    let fit = if l.size.0 <= 2400.0 { " fit" } else { "" };
    let _ = write!(
        out,
        r#"<svg class="dag{fit}" xmlns="http://www.w3.org/2000/svg" width="{:.0}" height="{:.0}" viewBox="0 0 {:.0} {:.0}" role="img" aria-label="the pipeline's stages and their inputs">"#,
        l.size.0, l.size.1, l.size.0, l.size.1
    );
    out.push_str(r##"<defs><marker id="dag-arrow" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="7" markerHeight="7" orient="auto-start-reverse"><path d="M0,0 L10,5 L0,10 z" fill="#8a8f98"/></marker></defs>"##);
    out.push_str(r#"<g class="edges">"#);
    for route in &l.routes {
        out.push_str(&path(route));
    }
    out.push_str("</g>");
    for (node, &(x, y)) in nodes.iter().zip(&l.positions) {
        let name = escape(&cut(node.name));
        let kind = escape(&cut(node.kind));
        let _ = write!(
            out,
            r##"<a href="#{id}"><g class="node {class}"><title>{name} ({kind}): {state}</title><rect x="{x:.1}" y="{y:.1}" width="{w:.1}" height="{h:.1}" rx="6"/><text x="{tx:.1}" y="{ny:.1}" class="name">{name}</text><text x="{tx:.1}" y="{ky:.1}" class="kind">{kind}</text></g></a>"##,
            id = escape(&stage_id(node.name)),
            class = node.state.class(),
            state = node.state.label(),
            tx = x + 10.0,
            ny = y + 17.0,
            ky = y + 32.0,
        );
    }
    out.push_str("</svg>");
    out
}

/// One edge: a horizontal-tangent curve between each pair of points that crosses a gap between
/// columns, straight lines through the columns, an arrow at the end.
fn path(route: &[(f64, f64)]) -> String {
    let mut d = String::new();
    let (x0, y0) = route[0];
    let _ = write!(d, "M{x0:.1},{y0:.1}");
    let last = route.len() - 1;
    for (i, pair) in route.windows(2).enumerate() {
        let ((x1, y1), (x2, y2)) = (pair[0], pair[1]);
        // The arrow's tip sits on the consumer's edge.
        let x2 = if i + 1 == last { x2 - 2.0 } else { x2 };
        if i % 2 == 0 {
            let bend = ((x2 - x1) / 2.0).max(20.0);
            let _ =
                write!(d, " C{:.1},{y1:.1} {:.1},{y2:.1} {x2:.1},{y2:.1}", x1 + bend, x2 - bend);
        } else {
            let _ = write!(d, " L{x2:.1},{y2:.1}");
        }
    }
    format!(r#"<path d="{d}" marker-end="url(#dag-arrow)"/>"#)
}

fn cut(s: &str) -> String {
    if s.chars().count() > MAX_LABEL {
        let mut t: String = s.chars().take(MAX_LABEL - 1).collect();
        t.push('…');
        t
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn overlaps(l: &Layout) -> bool {
        let (w, h) = l.node;
        for (i, a) in l.positions.iter().enumerate() {
            for b in &l.positions[i + 1..] {
                if (a.0 - b.0).abs() < w && (a.1 - b.1).abs() < h {
                    return true;
                }
            }
        }
        false
    }

    fn inside(l: &Layout) -> bool {
        l.positions.iter().all(|&(x, y)| {
            x >= 0.0 && y >= 0.0 && x + l.node.0 <= l.size.0 && y + l.node.1 <= l.size.1
        })
    }

    #[test]
    fn producers_are_left_of_consumers_and_nodes_do_not_overlap() {
        // The quick pipeline's shape: prior → gan → pg, plain → … two branches → hist, stats.
        let edges = [
            (0, 1),
            (0, 2),
            (1, 2),
            (0, 3),
            (1, 3),
            (2, 4),
            (3, 5),
            (4, 6),
            (5, 7),
            (6, 8),
            (7, 8),
        ];
        let l = layout(9, &edges, 12);
        assert_eq!(l.ranks, [0, 1, 2, 2, 3, 3, 4, 4, 5]);
        for &(a, b) in &edges {
            assert!(l.positions[a].0 + l.node.0 < l.positions[b].0, "{a} → {b}");
        }
        assert!(!overlaps(&l));
        assert!(inside(&l));
    }

    #[test]
    fn an_edge_over_several_columns_passes_between_the_stages_there() {
        // prior → gan → pg, and prior → pg directly: the long edge must not cross gan's box.
        let edges = [(0, 1), (1, 2), (0, 2)];
        let l = layout(3, &edges, 6);
        let route = &l.routes[2];
        assert_eq!(route.len(), 4, "one virtual point: in and out of gan's column");
        let (gx, gy) = l.positions[1];
        let (w, h) = l.node;
        for &(x, y) in &route[1..3] {
            assert!((gx..=gx + w).contains(&x));
            assert!(y < gy || y > gy + h, "the edge runs through gan at y = {y}");
        }
        assert!(!overlaps(&l));
        assert!(inside(&l));
    }

    #[test]
    fn barycenters_keep_branches_apart() {
        // Two chains a0 → a1 → a2 and b0 → b1 → b2, listed crosswise in the second rank.
        let edges = [(0, 3), (1, 2), (3, 5), (2, 4)];
        let l = layout(6, &edges, 4);
        // a1 (3) follows a0 (0), which is above b0 (1), so a1 ends up above b1 (2).
        assert!(l.positions[3].1 < l.positions[2].1);
        assert!(l.positions[5].1 < l.positions[4].1);
    }

    #[test]
    fn a_wide_fan_out_wraps_into_columns() {
        let leaves = 565;
        let mut edges: Vec<(usize, usize)> = (1..=leaves).map(|i| (0, i)).collect();
        edges.extend((1..=leaves).map(|i| (i, leaves + 1)));
        let l = layout(leaves + 2, &edges, 8);
        assert!(!overlaps(&l));
        assert!(inside(&l));
        let columns: std::collections::BTreeSet<i64> =
            l.positions[1..=leaves].iter().map(|p| p.0 as i64).collect();
        assert_eq!(columns.len(), leaves.div_ceil(PER_COLUMN));
        assert!(l.size.1 < (PER_COLUMN as f64 + 1.0) * (NODE_HEIGHT + V_GAP) + 2.0 * MARGIN);
    }

    #[test]
    fn the_svg_links_every_node_and_escapes_names() {
        let nodes = [
            Node { name: "a", kind: "constant", state: State::Fresh },
            Node { name: "b", kind: "k<&>", state: State::Failed },
        ];
        let s = svg(&nodes, &[(0, 1)]);
        assert!(s.contains(r##"<a href="#stage-a"><g class="node fresh">"##));
        assert!(s.contains(r##"<a href="#stage-b"><g class="node failed">"##));
        assert!(s.contains("k&lt;&amp;&gt;"));
        assert_eq!(s.matches("marker-end=").count(), 1);
        assert!(s.contains(r#"class="dag fit""#));
        assert!(svg(&[], &[]).starts_with("<svg"));
    }
}
