//! World families and conditions (pure).
//!
//! A family decides the floor plan; a condition the light and the air:
//! - `tunnel`: one winding route of 6-10 straight legs joined by 30-90° bends, legs 1.5-3 m wide
//!   (the width changes at the bends), doorways (a wall across with a 1 m opening off the axis),
//!   pillars in the wide legs, short dead-end alcoves whose end is visible from their mouth. The
//!   end behind the start is closed (collapsed), the far end opens to daylight: the way on is the
//!   only way out. Walls are rough (brick, concrete) or metal, as in mines and plants.
//! - `rooms`: a chain of 4-6 rooms 4-6.5 m across joined by 1.1 m doorways at random offsets,
//!   with furniture (boxes) and pillars, the last room opening to daylight.
//! - `hall`: a 8-14 x 14-22 m hall with a jittered field of pillars and one lit opening in the
//!   far wall.
//! - `maze`: the original generator (`World::generate`): junctions, loops, rooms, dead ends.
//! - `mixed`: one of the four by seed.
//!
//! Conditions: `nominal` (well lit, textured, clear air), `dark`, `glare` (specular floor under
//! the lamps), `soot` (blackened walls, dimmer), `texture-poor` (plain surfaces), `fog` (smoke:
//! colours fade to grey with distance), `mixed` (one of dark, glare, soot, fog by seed).

use std::fmt;
use std::str::FromStr;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::map::{Cell, Grid, PlanParams, CELL_CM};
use super::{texture, World, WorldError, WorldParams};

/// Which kind of floor plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Family {
    /// One winding route, closed behind the start, open at the far end.
    Tunnel,
    /// A chain of rooms joined by offset doorways.
    Rooms,
    /// A hall with a field of pillars and one lit exit.
    Hall,
    /// The original maze generator: junctions, loops, dead ends.
    Maze,
    /// One of the four, by seed.
    Mixed,
}

/// Light, surfaces and air.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Condition {
    /// Well lit, textured, clear air.
    Nominal,
    /// Near dark.
    Dark,
    /// Specular floor glare under the lamps.
    Glare,
    /// Soot on the walls, dimmer light.
    Soot,
    /// Plain walls, floor and ceiling.
    TexturePoor,
    /// Smoke: colours fade with distance.
    Fog,
    /// One of dark, glare, soot and fog, by seed.
    Mixed,
}

impl Family {
    /// Every family, `mixed` last.
    pub const ALL: [Family; 5] = [
        Family::Tunnel,
        Family::Rooms,
        Family::Hall,
        Family::Maze,
        Family::Mixed,
    ];

    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Family::Tunnel => "tunnel",
            Family::Rooms => "rooms",
            Family::Hall => "hall",
            Family::Maze => "maze",
            Family::Mixed => "mixed",
        }
    }

    /// The concrete family of world `seed` (`mixed` picks one by seed).
    pub fn resolve(self, seed: u64) -> Family {
        match self {
            Family::Mixed => [Family::Tunnel, Family::Rooms, Family::Hall, Family::Maze]
                [(texture::hash(seed as i64, 7, 0x0FA1) % 4) as usize],
            f => f,
        }
    }
}

impl Condition {
    /// Every condition, `mixed` last.
    pub const ALL: [Condition; 7] = [
        Condition::Nominal,
        Condition::Dark,
        Condition::Glare,
        Condition::Soot,
        Condition::TexturePoor,
        Condition::Fog,
        Condition::Mixed,
    ];

    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Condition::Nominal => "nominal",
            Condition::Dark => "dark",
            Condition::Glare => "glare",
            Condition::Soot => "soot",
            Condition::TexturePoor => "texture-poor",
            Condition::Fog => "fog",
            Condition::Mixed => "mixed",
        }
    }

    /// The concrete condition of world `seed` (`mixed` picks dark, glare, soot or fog).
    pub fn resolve(self, seed: u64) -> Condition {
        match self {
            Condition::Mixed => [
                Condition::Dark,
                Condition::Glare,
                Condition::Soot,
                Condition::Fog,
            ][(texture::hash(seed as i64, 11, 0xC0D1) % 4) as usize],
            c => c,
        }
    }

    /// Sets the appearance fields of `p` for this condition (after [`Condition::resolve`]).
    fn apply(self, p: &mut WorldParams, r: &mut ChaCha8Rng) {
        p.brightness = r.gen_range(0.7..1.1);
        p.glare = 0.0;
        p.soot = 0.0;
        p.texture_poor = false;
        p.fog_per_m = 0.0;
        match self {
            Condition::Nominal | Condition::Mixed => {}
            Condition::Dark => p.brightness = r.gen_range(0.1..0.3),
            Condition::Glare => p.glare = r.gen_range(0.8..1.5),
            Condition::Soot => {
                p.soot = r.gen_range(0.5..0.9);
                p.brightness = r.gen_range(0.4..0.8);
            }
            Condition::TexturePoor => p.texture_poor = true,
            Condition::Fog => p.fog_per_m = r.gen_range(0.15..0.35),
        }
    }
}

fn parse_name<T: Copy>(
    all: &[T],
    name: fn(T) -> &'static str,
    s: &str,
    what: &str,
) -> Result<T, String> {
    let want = s.trim().to_ascii_lowercase().replace('_', "-");
    all.iter()
        .copied()
        .find(|v| name(*v) == want)
        .ok_or_else(|| {
            let names: Vec<&str> = all.iter().map(|v| name(*v)).collect();
            format!("unknown {what} '{s}' (one of {})", names.join(", "))
        })
}

impl FromStr for Family {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        parse_name(&Family::ALL, Family::name, s, "family")
    }
}

impl FromStr for Condition {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        parse_name(&Condition::ALL, Condition::name, s, "condition")
    }
}

impl fmt::Display for Family {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl fmt::Display for Condition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A floor plan of a family: cells (walls as `Wall(0)` = region styled later, `Wall(DOOR)` =
/// door material) and lamps, cm.
struct Layout {
    grid: Grid,
    lamps: Vec<[f32; 2]>,
    /// Where flights start, cm.
    start: [f32; 2],
}

/// Marker for door-material walls in a [`Layout`] before styling.
const DOOR: u8 = 250;

/// A straight leg: from `a` to `b`, free within `half` cm of the segment.
#[derive(Debug, Clone, Copy)]
struct Leg {
    a: [f32; 2],
    b: [f32; 2],
    half: f32,
}

/// (distance from p to segment ab, position along it in cm, signed offset to its right in cm).
fn seg_coords(p: [f32; 2], a: [f32; 2], b: [f32; 2]) -> (f32, f32, f32) {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len = (dx * dx + dy * dy).sqrt().max(1e-3);
    let (ux, uy) = (dx / len, dy / len);
    let (px, py) = (p[0] - a[0], p[1] - a[1]);
    let along = px * ux + py * uy;
    // Right of the direction (x east, y north, clockwise yaw): (uy, -ux).
    let across = px * uy - py * ux;
    let t = along.clamp(0.0, len);
    let (cx, cy) = (a[0] + ux * t, a[1] + uy * t);
    let d = ((p[0] - cx).powi(2) + (p[1] - cy).powi(2)).sqrt();
    (d, along, across)
}

fn seg_seg_distance(a: &Leg, b: &Leg) -> f32 {
    let mut best = f32::INFINITY;
    for k in 0..=20 {
        let t = k as f32 / 20.0;
        let p = [
            a.a[0] + (a.b[0] - a.a[0]) * t,
            a.a[1] + (a.b[1] - a.a[1]) * t,
        ];
        best = best.min(seg_coords(p, b.a, b.b).0);
        let q = [
            b.a[0] + (b.b[0] - b.a[0]) * t,
            b.a[1] + (b.b[1] - b.a[1]) * t,
        ];
        best = best.min(seg_coords(q, a.a, a.b).0);
    }
    best
}

/// Every cell whose centre satisfies `f` becomes `c`.
fn paint(g: &mut Grid, c: Cell, f: impl Fn([f32; 2]) -> bool) {
    for j in 0..g.h as i64 {
        for i in 0..g.w as i64 {
            if f(Grid::centre(i, j)) {
                g.set(i, j, c);
            }
        }
    }
}

fn rect(p: [f32; 2], x0: f32, y0: f32, x1: f32, y1: f32) -> bool {
    p[0] >= x0 && p[0] < x1 && p[1] >= y0 && p[1] < y1
}

/// Marks the free cells of the top row as exits (beyond them: daylight).
fn open_top(g: &mut Grid) {
    let j = g.h as i64 - 1;
    for i in 0..g.w as i64 {
        if g.get(i, j) == Some(Cell::Free) {
            g.set(i, j, Cell::Exit);
        }
    }
}

const MARGIN_CM: f32 = 75.0;

fn tunnel_legs(r: &mut ChaCha8Rng) -> Vec<Leg> {
    for _attempt in 0..200 {
        let n = r.gen_range(6..=10usize);
        let mut h: f32 = r.gen_range(-30.0..30.0);
        let mut p = [0.0f32, 0.0];
        let mut legs: Vec<Leg> = Vec::new();
        let mut ok = true;
        for k in 0..n {
            if k > 0 {
                let turn: f32 = r.gen_range(30.0..=90.0);
                let lim = if k == n - 1 { 45.0 } else { 80.0 };
                let sign = if r.gen_bool(0.5) { 1.0 } else { -1.0 };
                if (h + sign * turn).abs() <= lim {
                    h += sign * turn;
                } else if (h - sign * turn).abs() <= lim {
                    h -= sign * turn;
                } else {
                    ok = false;
                    break;
                }
            }
            let len: f32 = r.gen_range(350.0..750.0);
            let half: f32 = r.gen_range(75.0..150.0);
            let b = [
                p[0] + len * h.to_radians().sin(),
                p[1] + len * h.to_radians().cos(),
            ];
            let leg = Leg { a: p, b, half };
            for old in legs.iter().take(legs.len().saturating_sub(1)) {
                if seg_seg_distance(old, &leg) < old.half + leg.half + 100.0 {
                    ok = false;
                }
            }
            if !ok {
                break;
            }
            legs.push(leg);
            p = b;
        }
        if ok {
            return legs;
        }
    }
    // Always reachable in practice; a straight-ish fallback keeps generation total.
    vec![
        Leg {
            a: [0.0, 0.0],
            b: [0.0, 500.0],
            half: 100.0,
        },
        Leg {
            a: [0.0, 500.0],
            b: [400.0, 900.0],
            half: 100.0,
        },
        Leg {
            a: [400.0, 900.0],
            b: [400.0, 1500.0],
            half: 100.0,
        },
    ]
}

fn tunnel(r: &mut ChaCha8Rng) -> Layout {
    let mut legs = tunnel_legs(r);
    let maxhalf = legs.iter().map(|l| l.half).fold(0.0, f32::max);
    let (mut x0, mut x1, mut y0) = (f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY);
    for l in &legs {
        for p in [l.a, l.b] {
            x0 = x0.min(p[0]);
            x1 = x1.max(p[0]);
            y0 = y0.min(p[1]);
        }
    }
    let last = legs[legs.len() - 1];
    let top = last.b[1] + 100.0;
    let (ox, oy) = (x0 - maxhalf - MARGIN_CM, y0 - maxhalf - MARGIN_CM);
    for l in &mut legs {
        l.a = [l.a[0] - ox, l.a[1] - oy];
        l.b = [l.b[0] - ox, l.b[1] - oy];
    }
    let w = ((x1 - ox + maxhalf + MARGIN_CM) / CELL_CM).ceil() as usize;
    let h = ((top - oy) / CELL_CM).ceil() as usize;
    let mut g = Grid::solid(w, h);
    // The last leg runs on through the top edge.
    let n = legs.len();
    if let Some(l) = legs.last_mut() {
        let (dx, dy) = (l.b[0] - l.a[0], l.b[1] - l.a[1]);
        let len = (dx * dx + dy * dy).sqrt().max(1.0);
        l.b = [l.b[0] + dx / len * 300.0, l.b[1] + dy / len * 300.0];
    }
    for l in &legs {
        paint(&mut g, Cell::Free, |p| seg_coords(p, l.a, l.b).0 < l.half);
    }
    let mut lamps = Vec::new();
    for (k, l) in legs.iter().enumerate() {
        let len = ((l.b[0] - l.a[0]).powi(2) + (l.b[1] - l.a[1]).powi(2)).sqrt();
        let (ux, uy) = ((l.b[0] - l.a[0]) / len, (l.b[1] - l.a[1]) / len);
        let at = |s: f32, off: f32| [l.a[0] + ux * s + uy * off, l.a[1] + uy * s - ux * off];
        lamps.push(at(len * 0.5, 0.0));
        let inner = k > 0 && k + 1 < n && len >= 450.0;
        let feature = r.gen_range(0.0..1.0f32);
        if inner && feature < 0.3 {
            // Doorway: a 25 cm wall across, a 1.1 m opening off the axis.
            let s = len * r.gen_range(0.4..0.6f32);
            let o = r.gen_range(-(l.half - 65.0).max(0.0)..=(l.half - 65.0).max(0.0));
            let l2 = *l;
            paint(&mut g, Cell::Wall(DOOR), |p| {
                let (d, along, across) = seg_coords(p, l2.a, l2.b);
                d < l2.half + 1.0 && (along - s).abs() < 12.5 && (across - o).abs() > 55.0
            });
        } else if inner && feature < 0.6 && l.half >= 105.0 {
            // Pillar: 50 cm square, off the axis; the wide side keeps >= 1.1 m.
            let s = len * r.gen_range(0.3..0.7f32);
            let o = r.gen_range(25.0..50.0f32) * if r.gen_bool(0.5) { 1.0 } else { -1.0 };
            let c = at(s, o);
            paint(&mut g, Cell::Wall(0), |p| {
                (p[0] - c[0]).abs() < 25.0 && (p[1] - c[1]).abs() < 25.0
            });
        } else if inner && feature < 0.85 {
            // Alcove: a short dead end off one side, straight, so its end shows from its mouth.
            let s = len * r.gen_range(0.3..0.7f32);
            let side = if r.gen_bool(0.5) { 1.0 } else { -1.0 };
            let depth = r.gen_range(100.0..200.0f32);
            let aw = r.gen_range(50.0..75.0f32);
            let (c0, c1) = (
                at(s, side * (l.half - 10.0)),
                at(s, side * (l.half + depth)),
            );
            let clear = legs
                .iter()
                .enumerate()
                .all(|(m, o)| m == k || seg_coords(c1, o.a, o.b).0 > o.half + aw + 75.0);
            if clear {
                paint(&mut g, Cell::Free, |p| seg_coords(p, c0, c1).0 < aw);
            }
        }
    }
    open_top(&mut g);
    let l0 = legs[0];
    let len0 = ((l0.b[0] - l0.a[0]).powi(2) + (l0.b[1] - l0.a[1]).powi(2))
        .sqrt()
        .max(1.0);
    let start = [
        l0.a[0] + (l0.b[0] - l0.a[0]) / len0 * 60.0,
        l0.a[1] + (l0.b[1] - l0.a[1]) / len0 * 60.0,
    ];
    Layout {
        grid: g,
        lamps,
        start,
    }
}

#[derive(Debug, Clone, Copy)]
struct Room {
    x0: f32,
    y0: f32,
    x1: f32,
    y1: f32,
}

const WALL_CM: f32 = 50.0;

fn rooms(r: &mut ChaCha8Rng) -> Layout {
    let (list, doors) = room_chain(r);
    let (mut x0, mut y0, mut x1, mut y1) = (
        f32::INFINITY,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NEG_INFINITY,
    );
    for m in &list {
        x0 = x0.min(m.x0);
        y0 = y0.min(m.y0);
        x1 = x1.max(m.x1);
        y1 = y1.max(m.y1);
    }
    let last = list[list.len() - 1];
    // The exit: a door in the last room's north wall and a corridor to the top edge.
    let ex = r.gen_range((last.x0 + 30.0)..(last.x1 - 140.0).max(last.x0 + 31.0));
    let top = y1 + 200.0;
    let (ox, oy) = (x0 - MARGIN_CM, y0 - MARGIN_CM);
    let sh = |m: Room| Room {
        x0: m.x0 - ox,
        y0: m.y0 - oy,
        x1: m.x1 - ox,
        y1: m.y1 - oy,
    };
    let w = ((x1 - ox + MARGIN_CM) / CELL_CM).ceil() as usize;
    let h = ((top - oy) / CELL_CM).ceil() as usize;
    let mut g = Grid::solid(w, h);
    let mut lamps = Vec::new();
    let rooms: Vec<Room> = list.iter().map(|m| sh(*m)).collect();
    for m in &rooms {
        paint(&mut g, Cell::Free, |p| rect(p, m.x0, m.y0, m.x1, m.y1));
        lamps.push([(m.x0 + m.x1) / 2.0, (m.y0 + m.y1) / 2.0]);
    }
    let mut openings: Vec<[f32; 4]> = doors
        .iter()
        .map(|d| [d[0] - ox, d[1] - oy, d[2] - ox, d[3] - oy])
        .collect();
    let lastr = rooms[rooms.len() - 1];
    openings.push([ex - ox, lastr.y1 - 1.0, ex - ox + 110.0, top - oy + 100.0]);
    for d in &openings {
        paint(&mut g, Cell::Free, |p| rect(p, d[0], d[1], d[2], d[3]));
    }
    // Furniture keeps clear of the start (the first room's centre) as of the doorways.
    let r0 = rooms[0];
    let start = [(r0.x0 + r0.x1) / 2.0, (r0.y0 + r0.y1) / 2.0];
    openings.push([
        start[0] - 40.0,
        start[1] - 40.0,
        start[0] + 40.0,
        start[1] + 40.0,
    ]);
    place_furniture(&mut g, &rooms, &openings, r);
    open_top(&mut g);
    Layout {
        grid: g,
        lamps,
        start,
    }
}

/// A chain of 4 to 6 rooms, each through a 110 cm door from the one before (north, east or
/// west, never doubling back horizontally), in world centimetres, with the door openings as
/// (x0, y0, x1, y1).
fn room_chain(r: &mut ChaCha8Rng) -> (Vec<Room>, Vec<[f32; 4]>) {
    let n = r.gen_range(4..=6usize);
    let mut list = vec![Room {
        x0: 0.0,
        y0: 0.0,
        x1: r.gen_range(400.0..650.0),
        y1: r.gen_range(400.0..650.0),
    }];
    // Doors: (x0, y0, x1, y1) of the opening cut through a wall.
    let mut doors: Vec<[f32; 4]> = Vec::new();
    let mut last_h = 0i32;
    let mut tries = 0;
    while list.len() < n && tries < 400 {
        tries += 1;
        let cur = list[list.len() - 1];
        let (w, h) = (r.gen_range(400.0..650.0f32), r.gen_range(400.0..650.0f32));
        let dir = match r.gen_range(0..4) {
            0 | 1 => 0,
            2 => 1,
            _ => -1,
        };
        if dir != 0 && dir == -last_h {
            continue;
        }
        let (room, door) = if dir == 0 {
            let x0 = r.gen_range((cur.x0 - w + 160.0)..(cur.x1 - 160.0));
            let room = Room {
                x0,
                y0: cur.y1 + WALL_CM,
                x1: x0 + w,
                y1: cur.y1 + WALL_CM + h,
            };
            let (lo, hi) = (cur.x0.max(room.x0) + 30.0, cur.x1.min(room.x1) - 140.0);
            if hi <= lo {
                continue;
            }
            let d = r.gen_range(lo..hi);
            (room, [d, cur.y1 - 1.0, d + 110.0, room.y0 + 1.0])
        } else {
            let y0 = r.gen_range((cur.y0 - h + 160.0)..(cur.y1 - 160.0));
            let room = if dir > 0 {
                Room {
                    x0: cur.x1 + WALL_CM,
                    y0,
                    x1: cur.x1 + WALL_CM + w,
                    y1: y0 + h,
                }
            } else {
                Room {
                    x0: cur.x0 - WALL_CM - w,
                    y0,
                    x1: cur.x0 - WALL_CM,
                    y1: y0 + h,
                }
            };
            let (lo, hi) = (cur.y0.max(room.y0) + 30.0, cur.y1.min(room.y1) - 140.0);
            if hi <= lo {
                continue;
            }
            let d = r.gen_range(lo..hi);
            let (a, b) = if dir > 0 {
                (cur.x1, room.x0)
            } else {
                (room.x1, cur.x0)
            };
            (room, [a - 1.0, d, b + 1.0, d + 110.0])
        };
        let overlaps = list.iter().any(|o| {
            room.x0 < o.x1 + WALL_CM
                && room.x1 > o.x0 - WALL_CM
                && room.y0 < o.y1 + WALL_CM
                && room.y1 > o.y0 - WALL_CM
        });
        if overlaps {
            continue;
        }
        if dir != 0 {
            last_h = dir;
        }
        list.push(room);
        doors.push(door);
    }
    (list, doors)
}

/// Furniture: one to three boxes and pillars per room, >= 70 cm from walls and each other and
/// 160 cm from every opening (doorways and the start).
fn place_furniture(g: &mut Grid, rooms: &[Room], openings: &[[f32; 4]], r: &mut ChaCha8Rng) {
    for m in rooms {
        let mut placed: Vec<[f32; 4]> = Vec::new();
        for _ in 0..r.gen_range(1..=3) {
            for _try in 0..20 {
                let (bw, bh) = if r.gen_bool(0.3) {
                    (50.0, 50.0)
                } else {
                    (r.gen_range(50.0..110.0f32), r.gen_range(50.0..110.0f32))
                };
                let bx = r.gen_range(m.x0 + 70.0..(m.x1 - 70.0 - bw).max(m.x0 + 71.0));
                let by = r.gen_range(m.y0 + 70.0..(m.y1 - 70.0 - bh).max(m.y0 + 71.0));
                let b = [bx, by, bx + bw, by + bh];
                let near_door = openings.iter().any(|d| {
                    let (cx, cy) = ((d[0] + d[2]) / 2.0, (d[1] + d[3]) / 2.0);
                    let dx = (cx - b[0].max(cx.min(b[2]))).abs();
                    let dy = (cy - b[1].max(cy.min(b[3]))).abs();
                    dx * dx + dy * dy < 160.0 * 160.0
                });
                let near_box = placed.iter().any(|o| {
                    b[0] < o[2] + 70.0
                        && b[2] > o[0] - 70.0
                        && b[1] < o[3] + 70.0
                        && b[3] > o[1] - 70.0
                });
                if b[2] > m.x1 - 70.0 || b[3] > m.y1 - 70.0 || near_door || near_box {
                    continue;
                }
                paint(g, Cell::Wall(0), |p| rect(p, b[0], b[1], b[2], b[3]));
                placed.push(b);
                break;
            }
        }
    }
}

fn hall(r: &mut ChaCha8Rng) -> Layout {
    let (hw, hl) = (
        r.gen_range(800.0..1400.0f32),
        r.gen_range(1400.0..2200.0f32),
    );
    let ex = r.gen_range(100.0..(hw - 250.0));
    let (ox, oy) = (MARGIN_CM, MARGIN_CM);
    let top = oy + hl + 200.0;
    let w = ((hw + 2.0 * MARGIN_CM) / CELL_CM).ceil() as usize;
    let h = (top / CELL_CM).ceil() as usize;
    let mut g = Grid::solid(w, h);
    paint(&mut g, Cell::Free, |p| rect(p, ox, oy, ox + hw, oy + hl));
    paint(&mut g, Cell::Free, |p| {
        rect(p, ox + ex, oy + hl - 1.0, ox + ex + 150.0, top + 100.0)
    });
    let (sx, sy) = (r.gen_range(250.0..350.0f32), r.gen_range(250.0..350.0f32));
    let exit_c = [ox + ex + 75.0, oy + hl];
    let mut y = oy + r.gen_range(300.0..380.0f32);
    while y < oy + hl - 120.0 {
        let mut x = ox + r.gen_range(80.0..sx);
        while x < ox + hw - 80.0 {
            let c = [
                x + r.gen_range(-40.0..40.0f32),
                y + r.gen_range(-40.0..40.0f32),
            ];
            let near_exit = (c[0] - exit_c[0]).hypot(c[1] - exit_c[1]) < 200.0;
            let inside = c[0] > ox + 80.0 && c[0] < ox + hw - 80.0 && c[1] < oy + hl - 100.0;
            if inside && !near_exit {
                paint(&mut g, Cell::Wall(0), |p| {
                    (p[0] - c[0]).abs() < 25.0 && (p[1] - c[1]).abs() < 25.0
                });
            }
            x += sx;
        }
        y += sy;
    }
    let mut lamps = Vec::new();
    let mut ly = oy + 250.0;
    while ly < oy + hl {
        let mut lx = ox + 250.0;
        while lx < ox + hw {
            lamps.push([lx, ly]);
            lx += 500.0;
        }
        ly += 500.0;
    }
    // The lit exit: a lamp just inside the opening.
    lamps.push([exit_c[0], exit_c[1] - 80.0]);
    open_top(&mut g);
    let start = [ox + r.gen_range(100.0..(hw - 100.0)), oy + 100.0];
    Layout {
        grid: g,
        lamps,
        start,
    }
}

impl World {
    /// The world of `seed` in `family` under `condition` (`None`: the family's default, nominal
    /// for tunnel, rooms and hall; the maze keeps its own per-seed variety).
    pub fn generate_in(
        family: Family,
        condition: Option<Condition>,
        seed: u64,
    ) -> Result<World, WorldError> {
        let fam = family.resolve(seed);
        if fam == Family::Maze {
            let mut p = WorldParams::from_seed(seed);
            if let Some(c) = condition {
                let mut r = ChaCha8Rng::seed_from_u64(seed ^ 0xC0_4D17);
                c.resolve(seed).apply(&mut p, &mut r);
            }
            let mut w = World::generate_with(seed, p)?;
            w.family = Family::Maze;
            return Ok(w);
        }
        let salt = match fam {
            Family::Tunnel => 0x7A11_E100,
            Family::Rooms => 0x2005_0000,
            _ => 0x4A11_0000,
        };
        let mut r = ChaCha8Rng::seed_from_u64(seed ^ salt);
        let mut params = WorldParams {
            plan: PlanParams::default(),
            wall_height_cm: r.gen_range(230.0..300.0),
            brightness: 1.0,
            glare: 0.0,
            texture_poor: false,
            ambiguous: false,
            soot: 0.0,
            fog_per_m: 0.0,
        };
        // The condition draws from its own stream: the plan and the materials stay the same
        // whatever the condition.
        let mut rc = ChaCha8Rng::seed_from_u64(seed ^ 0xC0_4D17);
        condition
            .unwrap_or(Condition::Nominal)
            .resolve(seed)
            .apply(&mut params, &mut rc);
        let mut ra = ChaCha8Rng::seed_from_u64(seed ^ salt ^ 0x0A99_EA2A);
        let (mut walls, flats) = super::appearance(&params, &mut ra);
        if fam == Family::Tunnel && !params.texture_poor {
            // Mines and plants: rough or metal walls, no painted plaster.
            for s in walls.iter_mut().rev().skip(1) {
                if s.material == texture::Material::Plain {
                    s.material = texture::Material::Concrete;
                }
            }
        }
        let door = (walls.len() - 1) as u8;
        let layout = match fam {
            Family::Tunnel => tunnel(&mut r),
            Family::Rooms => rooms(&mut r),
            _ => hall(&mut r),
        };
        let mut grid = layout.grid;
        let regions = i64::from(door.max(1));
        for j in 0..grid.h as i64 {
            for i in 0..grid.w as i64 {
                match grid.get(i, j) {
                    Some(Cell::Wall(DOOR)) => grid.set(i, j, Cell::Wall(door)),
                    Some(Cell::Wall(_)) => {
                        let k = i64::from(texture::hash(i.div_euclid(20), j.div_euclid(20), seed))
                            % regions;
                        grid.set(i, j, Cell::Wall(k as u8));
                    }
                    _ => {}
                }
            }
        }
        // One exit point: the middle of the opening in the top row.
        let top = grid.h as i64 - 1;
        let cells: Vec<i64> = (0..grid.w as i64)
            .filter(|&i| grid.get(i, top) == Some(Cell::Exit))
            .collect();
        let exits = match (cells.first(), cells.last()) {
            (Some(&a), Some(&b)) => {
                let [x0, y] = Grid::centre(a, top);
                let [x1, _] = Grid::centre(b, top);
                vec![[(x0 + x1) / 2.0, y]]
            }
            _ => return Err(WorldError::NoExit(seed)),
        };
        let mut w = World::assemble(seed, params, grid, layout.lamps, exits, walls, flats)?;
        w.family = fam;
        let [x, y] = layout.start;
        let path = w.path_from(x, y).ok_or(WorldError::NoPath(seed))?;
        w.start = super::Pose2 {
            x,
            y,
            yaw: path.heading_at(40.0),
        };
        w.path = path;
        Ok(w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Path;

    fn exit_reached(w: &World) -> bool {
        let end = w.path.point_at(w.path.length());
        w.is_out(end[0], end[1]) || {
            let (i, j) = Grid::cell_of(end[0], end[1]);
            (-1..=1).any(|di| (-1..=1).any(|dj| w.grid.get(i + di, j + dj) == Some(Cell::Exit)))
        }
    }

    /// FNV-1a over a world's map: grid size and cells, start, route, exits, lamps, wall height,
    /// and its look (the conditions change only that).
    fn map_hash(w: &World) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for b in bytes {
                h = (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3);
            }
        };
        eat(&(w.grid.w as u64).to_le_bytes());
        eat(&(w.grid.h as u64).to_le_bytes());
        for c in w.grid.cells() {
            eat(&match c {
                Cell::Free => [0, 0],
                Cell::Wall(m) => [1, *m],
                Cell::Exit => [2, 0],
            });
        }
        let mut floats = vec![w.start.x, w.start.y, w.start.yaw, w.params.wall_height_cm];
        for p in w.path.points.iter().chain(&w.exits).chain(&w.lamps) {
            floats.extend_from_slice(p);
        }
        for f in floats {
            eat(&f.to_bits().to_le_bytes());
        }
        eat(format!("{:?}", w.appearance).as_bytes());
        h
    }

    /// The maps of a few training, development and check seeds per family, pinned: a change
    /// of a generator that moves them moves every figure measured on those seeds
    /// (docs/EXPERIMENTS.md, docs/RESULTS.md), so it must show here and be re-measured.
    #[test]
    fn the_maps_of_training_development_and_check_seeds_are_pinned() {
        let pinned: &[(Family, Option<Condition>, u64, u64)] = &[
            // (family, condition, seed, hash)
            (Family::Tunnel, None, 1000, 0xffd69ca49f462b99),
            (Family::Tunnel, None, 5000, 0xed0b2e4a7a5353cc),
            (Family::Tunnel, None, 10000, 0x899daabb659d19ed),
            (Family::Tunnel, None, 10099, 0xbaa8a7362d33e0f3),
            (Family::Rooms, None, 1000, 0xa981b6146439bf72),
            (Family::Rooms, None, 5000, 0x37450ad5c6d2b919),
            (Family::Rooms, None, 10000, 0xcd6bbb7f3fc237f4),
            (Family::Rooms, None, 10099, 0x9742598436d7b677),
            (Family::Hall, None, 1000, 0xdafe4e05199e3360),
            (Family::Hall, None, 5000, 0x2a4f35bbb04e22b9),
            (Family::Hall, None, 10000, 0x72ba06419fda526f),
            (Family::Hall, None, 10099, 0x86b25135f071e5c8),
            (Family::Maze, None, 1000, 0xe2b055c5d94e305f),
            (Family::Maze, None, 5000, 0xeabf8ccd79e571ff),
            (Family::Maze, None, 10000, 0x1cc2596ba6cb8f0f),
            (Family::Maze, None, 10099, 0xe5d5a3388247d8cf),
            (
                Family::Tunnel,
                Some(Condition::Mixed),
                10000,
                0x899daabb659d19ed,
            ),
            (
                Family::Tunnel,
                Some(Condition::Mixed),
                10001,
                0x5cb95cb53ccde2ce,
            ),
            (
                Family::Tunnel,
                Some(Condition::Mixed),
                10002,
                0x94f4a3ff774b199d,
            ),
            (
                Family::Tunnel,
                Some(Condition::Mixed),
                10003,
                0xbb339b2f97b97193,
            ),
        ];
        let mut got = Vec::new();
        for fam in [Family::Tunnel, Family::Rooms, Family::Hall, Family::Maze] {
            for seed in [1000, 5000, 10000, 10099] {
                got.push((
                    fam,
                    None,
                    seed,
                    map_hash(&World::generate_in(fam, None, seed).unwrap()),
                ));
            }
        }
        let mixed = Some(Condition::Mixed);
        for seed in 10000..10004 {
            let w = World::generate_in(Family::Tunnel, mixed, seed).unwrap();
            got.push((Family::Tunnel, mixed, seed, map_hash(&w)));
        }
        for g in &got {
            // The table's rows, to paste after a deliberate change of a generator.
            let cond =
                g.1.map_or("None".into(), |c| format!("Some(Condition::{c:?})"));
            println!(
                "            (Family::{:?}, {cond}, {}, {:#018x}),",
                g.0, g.2, g.3
            );
        }
        assert_eq!(
            got.as_slice(),
            pinned,
            "a world map moved: re-measure the figures on these seeds"
        );
    }

    #[test]
    fn every_family_has_a_route_to_its_exit() {
        for fam in [Family::Tunnel, Family::Rooms, Family::Hall, Family::Maze] {
            for seed in 0..12 {
                let w = World::generate_in(fam, None, seed).unwrap();
                assert_eq!(w.family, fam);
                assert!(
                    w.path.length() > 800.0,
                    "{fam} {seed}: path {}",
                    w.path.length()
                );
                assert!(
                    exit_reached(&w),
                    "{fam} {seed}: path does not end at an exit"
                );
                assert!(
                    !w.collides(w.start.x, w.start.y, 20.0),
                    "{fam} {seed}: start in a wall"
                );
                // The route keeps a drone-sized disc clear of the walls all along.
                let mut s = 0.0;
                while s < w.path.length() {
                    let p = w.path.point_at(s);
                    assert!(
                        !w.collides(p[0], p[1], 10.0),
                        "{fam} {seed}: route touches a wall at {s}"
                    );
                    s += Path::STEP;
                }
                if fam != Family::Maze {
                    assert_eq!(w.exits.len(), 1, "{fam} {seed}: one way out");
                }
            }
        }
    }

    #[test]
    fn tunnel_is_closed_behind_the_start_and_has_one_way_on() {
        for seed in 0..12 {
            let w = World::generate_in(Family::Tunnel, None, seed).unwrap();
            // Behind the start: a wall within 2.5 m (60 cm + the leg's rounded, closed end).
            let back = wrap_back(w.start.yaw).to_radians();
            let q = [
                w.start.x + 250.0 * back.sin(),
                w.start.y + 250.0 * back.cos(),
            ];
            assert!(
                w.sweep_collides([w.start.x, w.start.y], q, 5.0),
                "seed {seed}: open behind"
            );
            // Every free cell reaches the exit, and no free cell is farther from the route than
            // the deepest alcove allows (half a leg + 2 m + its half width): dead ends are
            // short and straight.
            let mut far = 0;
            for j in 0..w.grid.h as i64 {
                for i in 0..w.grid.w as i64 {
                    if w.grid.get(i, j) == Some(Cell::Free) {
                        let [x, y] = Grid::centre(i, j);
                        assert!(w.path_from(x, y).is_some(), "seed {seed}: cell cut off");
                        let (_, d) = w.path.nearest(x, y);
                        if d > 430.0 {
                            far += 1;
                        }
                    }
                }
            }
            assert_eq!(far, 0, "seed {seed}: {far} cells far from the route");
        }
    }

    fn wrap_back(yaw: f32) -> f32 {
        crate::world::wrap_deg(yaw + 180.0)
    }

    #[test]
    fn straight_flight_does_not_solve_the_families() {
        // From the start facing along the route, a straight line hits a wall before the exit
        // in most worlds.
        for fam in [Family::Tunnel, Family::Rooms, Family::Hall] {
            let mut solved = 0;
            for seed in 0..20 {
                let w = World::generate_in(fam, None, seed).unwrap();
                let a = w.start.yaw.to_radians();
                let mut p = [w.start.x, w.start.y];
                let mut out = false;
                for _ in 0..1000 {
                    let q = [p[0] + 5.0 * a.sin(), p[1] + 5.0 * a.cos()];
                    if w.collides(q[0], q[1], 10.0) {
                        break;
                    }
                    if w.is_out(q[0], q[1]) {
                        out = true;
                        break;
                    }
                    p = q;
                }
                solved += usize::from(out);
            }
            assert!(solved <= 6, "{fam}: straight line solves {solved} of 20");
        }
    }

    #[test]
    fn conditions_change_the_look_not_the_plan() {
        let a = World::generate_in(Family::Tunnel, Some(Condition::Nominal), 5).unwrap();
        let b = World::generate_in(Family::Tunnel, Some(Condition::Fog), 5).unwrap();
        let d = World::generate_in(Family::Tunnel, Some(Condition::Dark), 5).unwrap();
        assert_eq!(a.grid, b.grid);
        assert!(b.params.fog_per_m > 0.0 && a.params.fog_per_m == 0.0);
        assert!(d.params.brightness < 0.35 && a.params.brightness >= 0.7);
        for seed in 0..8 {
            let c = Condition::Mixed.resolve(seed);
            assert!(matches!(
                c,
                Condition::Dark | Condition::Glare | Condition::Soot | Condition::Fog
            ));
        }
        assert_eq!(
            "texture-poor".parse::<Condition>(),
            Ok(Condition::TexturePoor)
        );
        assert!("lava".parse::<Family>().unwrap_err().contains("tunnel"));
    }
}
