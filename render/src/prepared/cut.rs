//! Cutting a BVH into treelets: groups of sibling nodes (a node's internal children,
//! which the compressed wide BVH stores contiguously) are the unit; treelets grow from
//! their root greedily towards the largest surface area while they fit a byte budget
//! (Aila & Karras 2010, scaled from cache lines to treelets of megabytes or gigabytes).

use crate::accel::{BLOCK_LANES, BvhNode};
use std::borrow::Cow;
use std::collections::BinaryHeap;

/// A run of nodes that are the internal children of one node (or the root alone).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Group {
    /// First node.
    pub first: u32,
    /// Number of nodes.
    pub count: u32,
}

/// The group structure of a BVH with the sizes and areas the cut needs. Its tables are
/// owned where it was just analysed, or borrowed from the file `prepare` spilled it to
/// (`super::spill`): a scene's trees take about 2 bytes a triangle, which `prepare`
/// must not hold for the whole scene at once.
pub struct GroupTree<'a> {
    /// All groups; group 0 is the root.
    pub groups: Cow<'a, [Group]>,
    /// Child groups of group `g`: `child_list[child_start[g]..child_start[g + 1]]` (one
    /// table, not a vector per group: a scene has millions of groups).
    pub child_start: Cow<'a, [u32]>,
    /// The child groups of every group, group after group.
    pub child_list: Cow<'a, [u32]>,
    /// Bytes of each group: its nodes, their triangle blocks and the blocks' triangles.
    pub bytes: Cow<'a, [u64]>,
    /// Surface area of each group's bounds.
    pub area: Cow<'a, [f32]>,
    /// Blocks of each node: `[first, count]`.
    pub node_blocks: Cow<'a, [[u32; 2]]>,
}

/// Bounds of every node, from its parent's quantised child boxes (the root's from its
/// children).
fn node_boxes(nodes: &[BvhNode]) -> Vec<([f32; 3], [f32; 3])> {
    let mut boxes = vec![([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]); nodes.len()];
    for (ni, n) in nodes.iter().enumerate() {
        let step = [0, 1, 2].map(|a| f32::from_bits((n.e[a] as u32) << 23));
        let mut internal = 0u32;
        for slot in 0..8 {
            if n.child_meta[slot] == 0 {
                continue;
            }
            let lo = [0, 1, 2].map(|a| n.p[a] + step[a] * n.q[2 * a][slot] as f32);
            let hi = [0, 1, 2].map(|a| n.p[a] + step[a] * n.q[2 * a + 1][slot] as f32);
            if ni == 0 {
                for a in 0..3 {
                    boxes[0].0[a] = boxes[0].0[a].min(lo[a]);
                    boxes[0].1[a] = boxes[0].1[a].max(hi[a]);
                }
            }
            if n.imask & (1 << slot) != 0 {
                let c = (n.child_base + internal) as usize;
                internal += 1;
                if c < boxes.len() {
                    boxes[c] = (lo, hi);
                }
            }
        }
    }
    boxes
}

fn area(b: &([f32; 3], [f32; 3])) -> f32 {
    let d = [0, 1, 2].map(|a| (b.1[a] - b.0[a]).max(0.0));
    2.0 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])
}

/// The blocks holding a node's leaf triangles.
pub fn node_block_range(n: &BvhNode) -> [u32; 2] {
    let mut end = 0u32;
    for slot in 0..8 {
        let m = n.child_meta[slot];
        if m == 0 || n.imask & (1 << slot) != 0 {
            continue;
        }
        let off = (m & 0x1f) as u32;
        let count = (m >> 5).count_ones();
        end = end.max(off + count);
    }
    [n.tri_block_base, end.div_ceil(BLOCK_LANES as u32)]
}

impl GroupTree<'static> {
    /// Analyse `nodes`; `block_bytes(b)` is what block `b` costs with its triangles.
    pub fn new(nodes: &[BvhNode], block_bytes: &dyn Fn(u32) -> u64) -> GroupTree<'static> {
        let node_blocks: Vec<[u32; 2]> = nodes.iter().map(node_block_range).collect();
        let mut groups = Vec::new();
        let mut child_start = Vec::new();
        let mut child_list = Vec::new();
        let mut group_bytes = Vec::new();
        let mut areas = Vec::new();
        let boxes = node_boxes(nodes);
        // The root group, if there are nodes at all.
        let mut stack: Vec<Group> = (!nodes.is_empty())
            .then_some(Group { first: 0, count: 1 })
            .into_iter()
            .collect();
        while let Some(g) = stack.pop() {
            groups.push(g);
            let mut bytes = 0u64;
            let mut b = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
            for ni in g.first..g.first + g.count {
                let n = &nodes[ni as usize];
                bytes += std::mem::size_of::<BvhNode>() as u64;
                let [bb, bc] = node_blocks[ni as usize];
                for blk in bb..bb + bc {
                    bytes += block_bytes(blk);
                }
                for a in 0..3 {
                    b.0[a] = b.0[a].min(boxes[ni as usize].0[a]);
                    b.1[a] = b.1[a].max(boxes[ni as usize].1[a]);
                }
                if n.imask != 0 {
                    stack.push(Group {
                        first: n.child_base,
                        count: n.imask.count_ones(),
                    });
                }
            }
            group_bytes.push(bytes);
            areas.push(area(&b));
        }
        // Link parents to children: a group's nodes' child groups.
        let mut first_to_group = std::collections::HashMap::with_capacity(groups.len());
        for (i, g) in groups.iter().enumerate() {
            first_to_group.insert(g.first, i as u32);
        }
        child_start.reserve_exact(groups.len() + 1);
        for g in &groups {
            child_start.push(child_list.len() as u32);
            for ni in g.first..g.first + g.count {
                let n = &nodes[ni as usize];
                if n.imask != 0
                    && let Some(&c) = first_to_group.get(&n.child_base)
                {
                    child_list.push(c);
                }
            }
        }
        child_start.push(child_list.len() as u32);
        child_list.shrink_to_fit();
        groups.shrink_to_fit();
        group_bytes.shrink_to_fit();
        areas.shrink_to_fit();
        GroupTree {
            groups: Cow::Owned(groups),
            child_start: Cow::Owned(child_start),
            child_list: Cow::Owned(child_list),
            bytes: Cow::Owned(group_bytes),
            area: Cow::Owned(areas),
            node_blocks: Cow::Owned(node_blocks),
        }
    }
}

impl GroupTree<'_> {
    /// The child groups of group `g`.
    pub fn children(&self, g: u32) -> &[u32] {
        let g = g as usize;
        &self.child_list[self.child_start[g] as usize..self.child_start[g + 1] as usize]
    }

    /// Total bytes.
    pub fn total_bytes(&self) -> u64 {
        self.bytes.iter().sum()
    }
}

#[derive(PartialEq)]
struct ByArea(f32, u32);
impl Eq for ByArea {}
impl PartialOrd for ByArea {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for ByArea {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&o.0).then(o.1.cmp(&self.1))
    }
}

/// Grow one treelet from group `root` within `budget` bytes: repeatedly add the frontier
/// group of largest surface area that still fits. Returns the groups taken (root first)
/// and the frontier groups that did not fit (roots of further treelets).
pub fn grow(tree: &GroupTree, root: u32, budget: u64) -> (Vec<u32>, Vec<u32>) {
    let mut taken = vec![root];
    let mut used = tree.bytes[root as usize];
    let mut heap = BinaryHeap::new();
    let mut rest = Vec::new();
    for &c in tree.children(root) {
        heap.push(ByArea(tree.area[c as usize], c));
    }
    while let Some(ByArea(_, g)) = heap.pop() {
        let b = tree.bytes[g as usize];
        if used + b <= budget {
            used += b;
            taken.push(g);
            for &c in tree.children(g) {
                heap.push(ByArea(tree.area[c as usize], c));
            }
        } else {
            rest.push(g);
        }
    }
    (taken, rest)
}

/// Cut a whole tree (from the `pending` roots) into treelets of at most `budget` bytes.
pub fn cut(tree: &GroupTree, pending: Vec<u32>, budget: u64) -> Vec<Vec<u32>> {
    let mut out = Vec::new();
    let mut queue = std::collections::VecDeque::from(pending);
    while let Some(r) = queue.pop_front() {
        let (taken, rest) = grow(tree, r, budget);
        out.push(taken);
        queue.extend(rest);
    }
    out
}

/// First-fit-decreasing packing of item sizes into bins of `budget` (bins may start
/// partly used). Returns the bin of each item; bins beyond `initial.len()` are new.
pub fn pack(sizes: &[u64], initial: &[u64], budget: u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..sizes.len()).collect();
    order.sort_by(|&a, &b| sizes[b].cmp(&sizes[a]).then(a.cmp(&b)));
    let mut bins: Vec<u64> = initial.to_vec();
    let mut out = vec![0; sizes.len()];
    for i in order {
        match bins.iter().position(|&u| u + sizes[i] <= budget) {
            Some(b) => {
                bins[b] += sizes[i];
                out[i] = b;
            }
            None => {
                bins.push(sizes[i]);
                out[i] = bins.len() - 1;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::TriBvh;
    use glam::Vec3;

    fn grid(n: usize) -> TriBvh {
        let mut tris = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let o = Vec3::new(i as f32, j as f32, ((i * 7 + j * 3) % 5) as f32 * 0.1);
                tris.push([o, o + Vec3::X, o + Vec3::Y]);
            }
        }
        TriBvh::build(&tris)
    }

    #[test]
    fn groups_cover_every_node_once_and_cut_respects_budget() {
        let bvh = grid(60);
        let nodes = bvh.parts().nodes;
        let tree = GroupTree::new(nodes, &|_| 320);
        let mut seen = vec![0u8; nodes.len()];
        for g in tree.groups.iter() {
            for n in g.first..g.first + g.count {
                seen[n as usize] += 1;
            }
        }
        assert!(
            seen.iter().all(|&s| s == 1),
            "every node in exactly one group"
        );
        let total = tree.total_bytes();
        let budget = total / 10;
        let treelets = cut(&tree, vec![0], budget);
        assert!(treelets.len() >= 10);
        let mut count = vec![0u8; tree.groups.len()];
        for t in &treelets {
            let bytes: u64 = t.iter().map(|&g| tree.bytes[g as usize]).sum();
            assert!(bytes <= budget);
            for &g in t {
                count[g as usize] += 1;
            }
        }
        assert!(
            count.iter().all(|&c| c == 1),
            "every group in exactly one treelet"
        );
        // The root treelet is grown towards large areas: it holds the root.
        assert_eq!(treelets[0][0], 0);
    }

    #[test]
    fn packing_fills_bins() {
        let bins = pack(&[6, 5, 4, 3, 2, 1], &[], 10);
        let mut used = vec![0; 1 + *bins.iter().max().unwrap()];
        for (i, &b) in bins.iter().enumerate() {
            used[b] += [6, 5, 4, 3, 2, 1][i];
        }
        assert!(used.iter().all(|&u| u <= 10));
        assert_eq!(used.len(), 3, "21 units need 3 bins of 10: {used:?}");
    }
}
