//! The pipeline's graph as an inline SVG, laid out here (no graphviz): stages in columns by
//! topological rank (the longest path from a stage without inputs), ordered within a column by
//! the barycenter of their neighbors (a few sweeps each way, ties kept in plan order), edges as
//! curves from a producer's right side to a consumer's left side. A column of more than
//! [`PER_COLUMN`] stages (a wide fan-out) wraps into several. Each node links to its stage's
//! section and is colored by its state.

use std::fmt::Write;

use super::html::{escape, stage_id};
use super::State;

/// Most stages stacked in one column before it wraps.
pub const PER_COLUMN: usize = 30;
const NODE_HEIGHT: f64 = 40.0;
const V_GAP: f64 = 14.0;
const H_GAP: f64 = 56.0;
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

/// Where each node goes: its top-left corner; all nodes share one size.
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    pub positions: Vec<(f64, f64)>,
    pub node: (f64, f64),
    pub size: (f64, f64),
    /// Each node's rank (column group).
    pub ranks: Vec<usize>,
}

/// Lays out `n` nodes (in topological order, as the plan has them) with `edges` (producer,
/// consumer); `longest` is the longest label in characters.
pub fn layout(n: usize, edges: &[(usize, usize)], longest: usize) -> Layout {
    let mut producers: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut consumers: Vec<Vec<usize>> = vec![Vec::new(); n];
    for &(from, to) in edges {
        producers[to].push(from);
        consumers[from].push(to);
    }
    // Plan order is topological, so one pass gives every longest path.
    let mut ranks = vec![0usize; n];
    for i in 0..n {
        ranks[i] = producers[i].iter().map(|&p| ranks[p] + 1).max().unwrap_or(0);
    }
    let rank_count = ranks.iter().max().map_or(0, |r| r + 1);
    let mut columns: Vec<Vec<usize>> = vec![Vec::new(); rank_count];
    for (i, &r) in ranks.iter().enumerate() {
        columns[r].push(i);
    }
    let mut order = vec![0.0f64; n];
    let renumber = |columns: &Vec<Vec<usize>>, order: &mut Vec<f64>| {
        for column in columns {
            for (pos, &i) in column.iter().enumerate() {
                order[i] = pos as f64;
            }
        }
    };
    renumber(&columns, &mut order);
    for sweep in 0..4 {
        let down = sweep % 2 == 0;
        let range: Vec<usize> = if down {
            (1..rank_count).collect()
        } else {
            (0..rank_count.saturating_sub(1)).rev().collect()
        };
        for r in range {
            let key = |i: usize| {
                let neighbors = if down { &producers[i] } else { &consumers[i] };
                if neighbors.is_empty() {
                    order[i]
                } else {
                    neighbors.iter().map(|&j| order[j]).sum::<f64>() / neighbors.len() as f64
                }
            };
            let mut keyed: Vec<(f64, usize)> = columns[r].iter().map(|&i| (key(i), i)).collect();
            keyed.sort_by(|a, b| a.0.total_cmp(&b.0));
            columns[r] = keyed.into_iter().map(|(_, i)| i).collect();
            for (pos, &i) in columns[r].iter().enumerate() {
                order[i] = pos as f64;
            }
        }
    }
    let width = (longest.min(MAX_LABEL) as f64 * CHAR_WIDTH + 24.0).max(110.0);
    let tallest = columns.iter().map(|c| c.len().min(PER_COLUMN)).max().unwrap_or(0);
    let height_of =
        |count: usize| count as f64 * NODE_HEIGHT + count.saturating_sub(1) as f64 * V_GAP;
    let total_height = height_of(tallest);
    let mut positions = vec![(0.0, 0.0); n];
    let mut x = MARGIN;
    for column in &columns {
        for (w, chunk) in column.chunks(PER_COLUMN).enumerate() {
            if w > 0 {
                x += width + WRAP_GAP;
            }
            // Short columns are centered against the tallest.
            let top = MARGIN + (total_height - height_of(chunk.len())) / 2.0;
            for (pos, &i) in chunk.iter().enumerate() {
                positions[i] = (x, top + pos as f64 * (NODE_HEIGHT + V_GAP));
            }
        }
        x += width + H_GAP;
    }
    let size = if n == 0 {
        (2.0 * MARGIN, 2.0 * MARGIN)
    } else {
        (x - H_GAP + MARGIN, total_height + 2.0 * MARGIN)
    };
    Layout { positions, node: (width, NODE_HEIGHT), size, ranks }
}

/// The SVG of `nodes` and `edges`; each node links to `#stage-NAME`.
pub fn svg(nodes: &[Node<'_>], edges: &[(usize, usize)]) -> String {
    let longest = nodes.iter().map(|n| n.name.chars().count().max(n.kind.chars().count())).max();
    let l = layout(nodes.len(), edges, longest.unwrap_or(0));
    let (w, h) = l.node;
    let mut out = String::new();
    let _ = write!(
        out,
        r#"<svg class="dag" xmlns="http://www.w3.org/2000/svg" width="{:.0}" height="{:.0}" viewBox="0 0 {:.0} {:.0}" role="img" aria-label="the pipeline's stages and their inputs">"#,
        l.size.0, l.size.1, l.size.0, l.size.1
    );
    out.push_str(r##"<defs><marker id="dag-arrow" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="7" markerHeight="7" orient="auto-start-reverse"><path d="M0,0 L10,5 L0,10 z" fill="#8a8f98"/></marker></defs>"##);
    out.push_str(r#"<g class="edges">"#);
    for &(from, to) in edges {
        let (fx, fy) = l.positions[from];
        let (tx, ty) = l.positions[to];
        let (x1, y1) = (fx + w, fy + h / 2.0);
        let (x2, y2) = (tx - 2.0, ty + h / 2.0);
        let bend = ((x2 - x1) / 2.0).max(30.0);
        let _ = write!(
            out,
            r#"<path d="M{x1:.1},{y1:.1} C{:.1},{y1:.1} {:.1},{y2:.1} {x2:.1},{y2:.1}" marker-end="url(#dag-arrow)"/>"#,
            x1 + bend,
            x2 - bend
        );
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
        assert!(svg(&[], &[]).starts_with("<svg"));
    }
}
