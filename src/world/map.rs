//! The floor plan of a world: a grid of 25 cm cells (free, wall or exit), generated from a seed
//! as a maze of junction nodes joined by corridors 1.5-3 m wide, with rooms, pillars, doorways,
//! dead ends, optional loops and one or more exits through the outer wall; plus the fields the
//! recovery path comes from (clearance to the nearest wall, cost-to-exit by Dijkstra).
//!
//! Coordinates: cell (i, j) covers x in [25 i, 25 (i + 1)) cm (east) and y in [25 j, 25 (j + 1))
//! cm (north). Outside the grid is open air (beyond an exit).

use rand::seq::SliceRandom;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Side of a grid cell, cm.
pub const CELL_CM: f32 = 25.0;

/// One grid cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cell {
    /// Empty floor.
    Free,
    /// A wall block; the value indexes [`super::Appearance::walls`].
    Wall(u8),
    /// Free floor that counts as "out": reaching it ends a flight successfully.
    Exit,
}

impl Cell {
    /// True for walls.
    pub fn is_wall(self) -> bool {
        matches!(self, Cell::Wall(_))
    }
}

/// A rectangular grid of cells.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// Columns (east).
    pub w: usize,
    /// Rows (north).
    pub h: usize,
    cells: Vec<Cell>,
}

impl Grid {
    /// A grid of walls (material 0).
    pub fn solid(w: usize, h: usize) -> Grid {
        Grid {
            w,
            h,
            cells: vec![Cell::Wall(0); w * h],
        }
    }

    /// Parses rows of `#` (wall, material 0), `0`-`9` (wall of that material), `.` (free) and
    /// `E` (exit). The first text row is the northernmost. Rows are padded with walls.
    pub fn from_ascii(rows: &[&str]) -> Grid {
        let h = rows.len();
        let w = rows.iter().map(|r| r.len()).max().unwrap_or(0);
        let mut g = Grid::solid(w, h);
        for (r, row) in rows.iter().enumerate() {
            let j = h - 1 - r;
            for (i, ch) in row.chars().enumerate() {
                let c = match ch {
                    '.' | ' ' => Cell::Free,
                    'E' => Cell::Exit,
                    d @ '0'..='9' => Cell::Wall(d as u8 - b'0'),
                    _ => Cell::Wall(0),
                };
                g.set(i as i64, j as i64, c);
            }
        }
        g
    }

    /// The cell at (i, j); `None` outside the grid.
    #[inline]
    pub fn get(&self, i: i64, j: i64) -> Option<Cell> {
        if i < 0 || j < 0 || i as usize >= self.w || j as usize >= self.h {
            return None;
        }
        self.cells.get(j as usize * self.w + i as usize).copied()
    }

    /// Sets a cell (ignored outside the grid).
    pub fn set(&mut self, i: i64, j: i64, c: Cell) {
        if i < 0 || j < 0 || i as usize >= self.w || j as usize >= self.h {
            return;
        }
        let w = self.w;
        if let Some(x) = self.cells.get_mut(j as usize * w + i as usize) {
            *x = c;
        }
    }

    /// All cells, row-major from the south-west corner.
    pub fn cells(&self) -> &[Cell] {
        &self.cells
    }

    /// The cell containing the point (x, y) cm.
    #[inline]
    pub fn cell_of(x: f32, y: f32) -> (i64, i64) {
        ((x / CELL_CM).floor() as i64, (y / CELL_CM).floor() as i64)
    }

    /// The centre of cell (i, j), cm.
    #[inline]
    pub fn centre(i: i64, j: i64) -> [f32; 2] {
        [(i as f32 + 0.5) * CELL_CM, (j as f32 + 0.5) * CELL_CM]
    }

    /// Distance, cm, from (x, y) to the nearest wall cell within `max_cells` cells (capped at
    /// `max_cells * CELL_CM`). Exact for axis-aligned wall blocks.
    pub fn clearance_at(&self, x: f32, y: f32, max_cells: i64) -> f32 {
        let (ci, cj) = Grid::cell_of(x, y);
        let cap = max_cells as f32 * CELL_CM;
        let mut best = cap * cap;
        for j in cj - max_cells..=cj + max_cells {
            for i in ci - max_cells..=ci + max_cells {
                if self.get(i, j).is_some_and(Cell::is_wall) {
                    let x0 = i as f32 * CELL_CM;
                    let y0 = j as f32 * CELL_CM;
                    let dx = (x0 - x).max(0.0).max(x - (x0 + CELL_CM));
                    let dy = (y0 - y).max(0.0).max(y - (y0 + CELL_CM));
                    best = best.min(dx * dx + dy * dy);
                }
            }
        }
        best.sqrt()
    }

    /// True when a disc of `radius` cm at (x, y) overlaps a wall cell.
    pub fn disc_hits_wall(&self, x: f32, y: f32, radius: f32) -> bool {
        let r = (radius / CELL_CM).ceil() as i64 + 1;
        self.clearance_at(x, y, r) < radius.max(1e-3)
    }
}

/// Generation settings of the floor plan.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PlanParams {
    /// Junction nodes east-west.
    pub nodes_x: usize,
    /// Junction nodes north-south.
    pub nodes_y: usize,
    /// Distance between neighbouring nodes, cells (20 = 5 m).
    pub spacing: usize,
    /// Edges added to the spanning tree (loops: several ways lead on).
    pub extra_loops: usize,
    /// Exits through the outer wall.
    pub exits: usize,
    /// Probability that a node is a room (3-4 m square, maybe with a pillar).
    pub room_prob: f64,
    /// Probability that a corridor has a doorway (a wall across it with a 1 m opening).
    pub door_prob: f64,
}

impl Default for PlanParams {
    fn default() -> Self {
        PlanParams {
            nodes_x: 5,
            nodes_y: 5,
            spacing: 20,
            extra_loops: 1,
            exits: 1,
            room_prob: 0.25,
            door_prob: 0.25,
        }
    }
}

/// Border of walls around the node grid, cells.
const MARGIN: usize = 2;
/// Doorway opening, cells (1 m).
const DOOR_OPENING: i64 = 4;

/// The generated plan before appearance: the grid plus the node layout (for lights and maps).
#[derive(Debug, Clone)]
pub struct Plan {
    /// The cells.
    pub grid: Grid,
    /// Node centres, cm (ceiling lamps hang here).
    pub nodes: Vec<[f32; 2]>,
    /// Node spacing, cells.
    pub spacing: usize,
    /// Exit openings: the point on the outer edge, cm.
    pub exits: Vec<[f32; 2]>,
    /// Wall material regions: the node index nearest each wall cell decides its style.
    pub door_material: u8,
}

fn node_corner(a: usize, spacing: usize) -> i64 {
    (MARGIN + a * spacing + spacing / 2) as i64
}

fn carve_rect(g: &mut Grid, i0: i64, j0: i64, i1: i64, j1: i64) {
    for j in j0.min(j1)..j0.max(j1) {
        for i in i0.min(i1)..i0.max(i1) {
            g.set(i, j, Cell::Free);
        }
    }
}

/// Generates a floor plan. `door_material` is the wall style index used for door walls.
pub fn generate_plan(p: &PlanParams, rng: &mut ChaCha8Rng, door_material: u8) -> Plan {
    let (nx, ny, s) = (p.nodes_x.max(2), p.nodes_y.max(2), p.spacing.max(12));
    let w = nx * s + 2 * MARGIN;
    let h = ny * s + 2 * MARGIN;
    let mut g = Grid::solid(w, h);
    let edges = corridor_graph(nx, ny, p.extra_loops, rng);
    // Widths.
    let widths: Vec<i64> = edges.iter().map(|_| 2 * rng.gen_range(3..=6i64)).collect();
    let mut node_side = vec![0i64; nx * ny];
    for (k, &(u, v)) in edges.iter().enumerate() {
        node_side[u] = node_side[u].max(widths[k]);
        node_side[v] = node_side[v].max(widths[k]);
    }
    let mut pillars = Vec::new();
    for (n, side) in node_side.iter_mut().enumerate() {
        if rng.gen_bool(p.room_prob.clamp(0.0, 1.0)) {
            *side = (*side).max(2 * rng.gen_range(6..=8i64));
            if rng.gen_bool(0.6) {
                pillars.push(n);
            }
        }
    }
    let corner = |n: usize| (node_corner(n % nx, s), node_corner(n / nx, s));
    for (n, &side) in node_side.iter().enumerate() {
        let (ci, cj) = corner(n);
        let hs = side / 2;
        carve_rect(&mut g, ci - hs, cj - hs, ci + hs, cj + hs);
    }
    let mut doors = Vec::new();
    for (k, &(u, v)) in edges.iter().enumerate() {
        let (ai, aj) = corner(u);
        let (bi, bj) = corner(v);
        let hw = widths[k] / 2;
        if ai == bi {
            carve_rect(&mut g, ai - hw, aj.min(bj), ai + hw, aj.max(bj));
        } else {
            carve_rect(&mut g, ai.min(bi), aj - hw, ai.max(bi), aj + hw);
        }
        if widths[k] >= 8 && rng.gen_bool(p.door_prob.clamp(0.0, 1.0)) {
            doors.push((ai, aj, bi, bj, hw));
        }
    }
    // Doorways: a wall across the corridor halfway, with a centred opening.
    for (ai, aj, bi, bj, hw) in doors {
        let (mi, mj) = ((ai + bi) / 2, (aj + bj) / 2);
        for o in -hw..hw {
            if (-DOOR_OPENING / 2..DOOR_OPENING / 2).contains(&o) {
                continue;
            }
            if ai == bi {
                g.set(mi + o, mj, Cell::Wall(door_material));
            } else {
                g.set(mi, mj + o, Cell::Wall(door_material));
            }
        }
    }
    for n in pillars {
        let (ci, cj) = corner(n);
        for (di, dj) in [(-1, -1), (0, -1), (-1, 0), (0, 0)] {
            g.set(ci + di, cj + dj, Cell::Wall(0));
        }
    }
    let exits = carve_exits(&mut g, &edges, (nx, ny, s), p.exits.max(1), rng);
    let nodes = (0..nx * ny)
        .map(|n| {
            let (ci, cj) = corner(n);
            [ci as f32 * CELL_CM, cj as f32 * CELL_CM]
        })
        .collect();
    Plan {
        grid: g,
        nodes,
        spacing: s,
        exits,
        door_material,
    }
}

/// The corridor graph on an nx x ny lattice of nodes: a spanning tree by randomised depth-first
/// search (long winding corridors with junctions and short dead ends), plus up to `extra_loops`
/// edges that close loops. Edges join node indices `b * nx + a`.
fn corridor_graph(
    nx: usize,
    ny: usize,
    extra_loops: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<(usize, usize)> {
    let idx = |a: usize, b: usize| b * nx + a;
    // Spanning tree by randomised depth-first search: long winding corridors with junctions.
    let mut visited = vec![false; nx * ny];
    let mut edges: Vec<(usize, usize)> = Vec::new();
    let mut stack = vec![(rng.gen_range(0..nx), rng.gen_range(0..ny))];
    if let Some(&(a, b)) = stack.first() {
        visited[idx(a, b)] = true;
    }
    while let Some(&(a, b)) = stack.last() {
        let mut nbrs: Vec<(usize, usize)> = Vec::new();
        if a > 0 {
            nbrs.push((a - 1, b));
        }
        if a + 1 < nx {
            nbrs.push((a + 1, b));
        }
        if b > 0 {
            nbrs.push((a, b - 1));
        }
        if b + 1 < ny {
            nbrs.push((a, b + 1));
        }
        nbrs.retain(|&(x, y)| !visited[idx(x, y)]);
        // Sometimes back up early: more junctions and short dead ends.
        if nbrs.is_empty() || (stack.len() > 2 && rng.gen_bool(0.15)) {
            if nbrs.is_empty() {
                stack.pop();
            } else {
                let i = rng.gen_range(0..stack.len());
                let n = stack.remove(i);
                stack.push(n);
            }
            continue;
        }
        let Some(&(x, y)) = nbrs.choose(rng) else {
            continue;
        };
        visited[idx(x, y)] = true;
        edges.push((idx(a, b), idx(x, y)));
        stack.push((x, y));
    }
    // Extra edges: loops.
    let mut tries = 0;
    let mut added = 0;
    while added < extra_loops && tries < 200 {
        tries += 1;
        let a = rng.gen_range(0..nx);
        let b = rng.gen_range(0..ny);
        let (x, y) = if rng.gen_bool(0.5) && a + 1 < nx {
            (a + 1, b)
        } else if b + 1 < ny {
            (a, b + 1)
        } else {
            continue;
        };
        let e = (idx(a, b), idx(x, y));
        if edges.iter().any(|&(u, v)| (u, v) == e || (v, u) == e) {
            continue;
        }
        edges.push(e);
        added += 1;
    }
    edges
}

/// Up to `want` exits at boundary nodes, dead ends first and at least three nodes apart: a
/// corridor from the node through the margin, whose outer cells are `Cell::Exit`. Returns the
/// exits' outer points in centimetres.
fn carve_exits(
    g: &mut Grid,
    edges: &[(usize, usize)],
    (nx, ny, s): (usize, usize, usize),
    want: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<[f32; 2]> {
    let (w, h) = (nx * s + 2 * MARGIN, ny * s + 2 * MARGIN);
    let corner = |n: usize| (node_corner(n % nx, s), node_corner(n / nx, s));
    let degree = |n: usize| edges.iter().filter(|&&(u, v)| u == n || v == n).count();
    let mut boundary: Vec<usize> = (0..nx * ny)
        .filter(|&n| {
            let (a, b) = (n % nx, n / nx);
            a == 0 || b == 0 || a + 1 == nx || b + 1 == ny
        })
        .collect();
    boundary.shuffle(rng);
    boundary.sort_by_key(|&n| degree(n));
    let mut exits = Vec::new();
    let mut used: Vec<usize> = Vec::new();
    for &n in &boundary {
        if exits.len() >= want {
            break;
        }
        let (a, b) = (n % nx, n / nx);
        if used
            .iter()
            .any(|&m| (m % nx).abs_diff(a) + (m / nx).abs_diff(b) < 3)
        {
            continue;
        }
        used.push(n);
        let (ci, cj) = corner(n);
        let hw = 3;
        let mut sides = Vec::new();
        if a == 0 {
            sides.push(0);
        }
        if a + 1 == nx {
            sides.push(1);
        }
        if b == 0 {
            sides.push(2);
        }
        if b + 1 == ny {
            sides.push(3);
        }
        let Some(&side) = sides.choose(rng) else {
            continue;
        };
        let (w, h) = (w as i64, h as i64);
        let m = MARGIN as i64;
        let (i0, j0, i1, j1, e0, f0, e1, f1, out) = match side {
            0 => (
                0,
                cj - hw,
                ci,
                cj + hw,
                0,
                cj - hw,
                m,
                cj + hw,
                [0.0, cj as f32],
            ),
            1 => (
                ci,
                cj - hw,
                w,
                cj + hw,
                w - m,
                cj - hw,
                w,
                cj + hw,
                [w as f32, cj as f32],
            ),
            2 => (
                ci - hw,
                0,
                ci + hw,
                cj,
                ci - hw,
                0,
                ci + hw,
                m,
                [ci as f32, 0.0],
            ),
            _ => (
                ci - hw,
                cj,
                ci + hw,
                h,
                ci - hw,
                h - m,
                ci + hw,
                h,
                [ci as f32, h as f32],
            ),
        };
        carve_rect(g, i0, j0, i1, j1);
        for j in f0..f1 {
            for i in e0..e1 {
                g.set(i, j, Cell::Exit);
            }
        }
        exits.push([out[0] * CELL_CM, out[1] * CELL_CM]);
    }
    exits
}

/// Clearance of every cell centre (cm, capped at `cap_cells` cells; 0 for walls).
pub fn clearance_field(g: &Grid, cap_cells: i64) -> Vec<f32> {
    let mut out = vec![0.0f32; g.w * g.h];
    for j in 0..g.h as i64 {
        for i in 0..g.w as i64 {
            if g.get(i, j).is_some_and(|c| !c.is_wall()) {
                let [x, y] = Grid::centre(i, j);
                out[j as usize * g.w + i as usize] = g.clearance_at(x, y, cap_cells);
            }
        }
    }
    out
}

/// Cost-to-exit of every cell (Dijkstra from all exit cells over 8-connected free cells, each
/// step weighted by `1 + (60 cm / clearance)²` so that paths keep to the middle of corridors),
/// and for each cell the next cell towards the exit (`u32::MAX` for none).
pub fn exit_field(g: &Grid, clearance: &[f32]) -> (Vec<f32>, Vec<u32>) {
    use std::cmp::Ordering;
    use std::collections::BinaryHeap;
    #[derive(PartialEq)]
    struct Item(f32, usize);
    impl Eq for Item {}
    impl PartialOrd for Item {
        fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
            Some(self.cmp(o))
        }
    }
    impl Ord for Item {
        fn cmp(&self, o: &Self) -> Ordering {
            o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
        }
    }
    let n = g.w * g.h;
    let mut cost = vec![f32::INFINITY; n];
    let mut next = vec![u32::MAX; n];
    let mut heap = BinaryHeap::new();
    for (k, c) in g.cells().iter().enumerate() {
        if *c == Cell::Exit {
            cost[k] = 0.0;
            heap.push(Item(0.0, k));
        }
    }
    let free = |i: i64, j: i64| g.get(i, j).is_some_and(|c| !c.is_wall());
    while let Some(Item(c, k)) = heap.pop() {
        if c > cost[k] {
            continue;
        }
        let (i, j) = ((k % g.w) as i64, (k / g.w) as i64);
        for (di, dj) in [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ] {
            let (a, b) = (i + di, j + dj);
            if !free(a, b) {
                continue;
            }
            if di != 0 && dj != 0 && !(free(i + di, j) && free(i, j + dj)) {
                continue;
            }
            let m = b as usize * g.w + a as usize;
            let clear = clearance[m].max(5.0);
            let step = if di != 0 && dj != 0 {
                std::f32::consts::SQRT_2
            } else {
                1.0
            };
            let nc = c + step * (1.0 + (60.0 / clear).powi(2));
            if nc < cost[m] {
                cost[m] = nc;
                next[m] = k as u32;
                heap.push(Item(nc, m));
            }
        }
    }
    (cost, next)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ascii_orientation() {
        let g = Grid::from_ascii(&["#E#", "#.#", "###"]);
        assert_eq!(g.get(1, 2), Some(Cell::Exit));
        assert_eq!(g.get(1, 1), Some(Cell::Free));
        assert_eq!(g.get(1, 0), Some(Cell::Wall(0)));
        assert_eq!(g.get(5, 0), None);
    }

    #[test]
    fn clearance_is_distance_to_wall_face() {
        let g = Grid::from_ascii(&["#####", "#...#", "#...#", "#...#", "#####"]);
        // Centre of the room: 1.5 cells to each wall face.
        let c = g.clearance_at(2.5 * CELL_CM, 2.5 * CELL_CM, 4);
        assert!((c - 1.5 * CELL_CM).abs() < 1e-3, "{c}");
        assert!(g.disc_hits_wall(1.2 * CELL_CM, 2.5 * CELL_CM, 10.0));
        assert!(!g.disc_hits_wall(2.5 * CELL_CM, 2.5 * CELL_CM, 30.0));
    }

    #[test]
    fn plan_has_exits_and_every_free_cell_reaches_one() {
        for seed in 0..10 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let p = generate_plan(&PlanParams::default(), &mut rng, 9);
            assert!(!p.exits.is_empty());
            let cl = clearance_field(&p.grid, 8);
            let (cost, _) = exit_field(&p.grid, &cl);
            for (k, c) in p.grid.cells().iter().enumerate() {
                if !c.is_wall() {
                    assert!(cost[k].is_finite(), "seed {seed}: cell {k} cut off");
                }
            }
        }
    }
}
