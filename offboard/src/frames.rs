//! Pictures of the cell: a top and a side orthographic view side by side, every N ticks.
//!
//! Top view (left): world y to the right, world x up (the robot's base below). Side view (right):
//! world y to the right, world z up. Drawn: the basket and its slopes, the socket with its hole,
//! the arm's links, the fingers, the peg (handle grey, tip orange), the wrist force as a red arrow
//! from the pinch point (5 mm per N), and in the side view's corner the hole's star (grey) with
//! the peg's star at its current roll (orange), so the tip's orientation is visible.

use std::path::PathBuf;

use nalgebra::{Point3, Vector3};
use rt_controller::runner::TickReport;
use sim_target::Cell;
use sim_target::geometry::{HANDLE_HALF, STAR_POINT_RADIUS, STAR_VALLEY_RADIUS, TIP_END_X, star_outline};
use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

/// Picture size, pixels.
const WIDTH: u32 = 1000;
const HEIGHT: u32 = 520;
/// Pixels per metre.
const SCALE: f32 = 700.0;

/// Writes a PNG every `every` ticks of each episode.
pub struct FrameWriter {
    dir: PathBuf,
    every: u32,
    episode: u32,
    tick: u32,
    failed: bool,
}

/// One of the two views: which world axes map to the picture's x and y.
#[derive(Clone, Copy)]
struct View {
    /// Picture x of world y = 0 and picture y of the vertical axis' zero.
    origin: (f32, f32),
    /// Whether the vertical axis is world z (side) or world x (top).
    side: bool,
}

impl View {
    fn map(&self, p: &Point3<f64>) -> (f32, f32) {
        let vertical = if self.side { p.z } else { p.x };
        (self.origin.0 + SCALE * p.y as f32, self.origin.1 - SCALE * vertical as f32)
    }
}

const TOP: View = View { origin: (250.0, 690.0), side: false };
const SIDE: View = View { origin: (750.0, 470.0), side: true };

fn paint(r: u8, g: u8, b: u8) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(r, g, b, 255);
    p.anti_alias = true;
    p
}

fn polyline(pixmap: &mut Pixmap, points: &[(f32, f32)], closed: bool, color: &Paint<'_>, width: f32) {
    let mut pb = PathBuilder::new();
    let Some(first) = points.first() else { return };
    pb.move_to(first.0, first.1);
    for p in &points[1..] {
        pb.line_to(p.0, p.1);
    }
    if closed {
        pb.close();
    }
    if let Some(path) = pb.finish() {
        pixmap.stroke_path(&path, color, &Stroke { width, ..Stroke::default() }, Transform::identity(), None);
    }
}

fn fill(pixmap: &mut Pixmap, points: &[(f32, f32)], color: &Paint<'_>) {
    let mut pb = PathBuilder::new();
    let Some(first) = points.first() else { return };
    pb.move_to(first.0, first.1);
    for p in &points[1..] {
        pb.line_to(p.0, p.1);
    }
    pb.close();
    if let Some(path) = pb.finish() {
        pixmap.fill_path(&path, color, FillRule::Winding, Transform::identity(), None);
    }
}

/// Projects a box (centre, half-extents along its own axes) into a view as its outline's corners.
fn box_outline(view: &View, centre: &Point3<f64>, axes: [Vector3<f64>; 3], half: [f64; 3]) -> Vec<(f32, f32)> {
    let mut pts: Vec<(f32, f32)> = Vec::with_capacity(8);
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                let p = centre + axes[0] * (sx * half[0]) + axes[1] * (sy * half[1]) + axes[2] * (sz * half[2]);
                pts.push(view.map(&p));
            }
        }
    }
    convex_hull(pts)
}

/// 2-D convex hull (monotone chain) of a few points.
fn convex_hull(mut pts: Vec<(f32, f32)>) -> Vec<(f32, f32)> {
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let cross = |o: (f32, f32), a: (f32, f32), b: (f32, f32)| (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0);
    let mut hull: Vec<(f32, f32)> = Vec::new();
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f32, f32)>> =
            if pass == 0 { Box::new(pts.iter()) } else { Box::new(pts.iter().rev()) };
        for &p in iter {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

fn draw_scenery(pixmap: &mut Pixmap, cell: &Cell) {
    let layout = &cell.config().layout;
    let floor = Point3::from(layout.basket_floor);
    let (h, r) = (layout.basket_half_size, layout.slope_height);
    let grey = paint(120, 120, 120);
    let light = paint(200, 200, 200);
    for view in [TOP, SIDE] {
        if view.side {
            // Floor line and the two slopes across y.
            let pts = [
                floor + Vector3::new(0.0, -h - r, r),
                floor + Vector3::new(0.0, -h, 0.0),
                floor + Vector3::new(0.0, h, 0.0),
                floor + Vector3::new(0.0, h + r, r),
            ];
            polyline(pixmap, &pts.map(|p| view.map(&p)), false, &grey, 2.0);
            polyline(
                pixmap,
                &[view.map(&Point3::new(0.0, -0.45, 0.0)), view.map(&Point3::new(0.0, 0.45, 0.0))],
                false,
                &light,
                1.0,
            );
        } else {
            for k in [h, h + r] {
                let c = [(-k, -k), (k, -k), (k, k), (-k, k)].map(|(x, y)| view.map(&(floor + Vector3::new(x, y, 0.0))));
                polyline(pixmap, &c, true, if k == h { &grey } else { &light }, 2.0);
            }
        }
        // Socket wall: 140 mm wide, 30 mm thick, from the table to 70 mm above the hole.
        let e = Point3::from(layout.hole_entrance);
        let wall_centre = e + Vector3::new(0.0, 0.015, (0.07 - e.z) / 2.0);
        let outline = box_outline(
            &view,
            &wall_centre,
            [Vector3::x(), Vector3::y(), Vector3::z()],
            [0.07, 0.015, (e.z + 0.07) / 2.0],
        );
        fill(pixmap, &outline, &paint(160, 170, 200));
        if view.side {
            let hole = [
                e + Vector3::new(0.0, 0.0, 0.009),
                e + Vector3::new(0.0, 0.03, 0.009),
                e + Vector3::new(0.0, 0.03, -0.009),
                e + Vector3::new(0.0, 0.0, -0.009),
            ];
            fill(pixmap, &hole.map(|p| view.map(&p)), &paint(255, 255, 255));
        }
    }
}

fn draw_arm(pixmap: &mut Pixmap, cell: &Cell) {
    let poses = cell.link_poses();
    let joints: Vec<Point3<f64>> = poses.iter().map(|p| Point3::from(p.translation.vector)).collect();
    let dark = paint(60, 60, 80);
    for view in [TOP, SIDE] {
        let pts: Vec<(f32, f32)> = joints.iter().map(|p| view.map(p)).collect();
        polyline(pixmap, &pts, false, &dark, 6.0);
        for f in cell.finger_positions() {
            let (x, y) = view.map(&f);
            if let Some(rect) = Rect::from_xywh(x - 4.0, y - 8.0, 8.0, 16.0) {
                pixmap.fill_rect(rect, &paint(40, 120, 40), Transform::identity(), None);
            }
        }
    }
}

fn draw_peg(pixmap: &mut Pixmap, cell: &Cell) {
    let peg = cell.peg_pose();
    let r = peg.rotation;
    let axes = [r * Vector3::x(), r * Vector3::y(), r * Vector3::z()];
    let mm = |v: f32| f64::from(v) / 1000.0;
    let handle_half = HANDLE_HALF.map(mm);
    let tip_len = mm(TIP_END_X) - handle_half[0];
    let tip_centre = Point3::from(peg.translation.vector) + axes[0] * (handle_half[0] + tip_len / 2.0);
    let tip_half = [tip_len / 2.0, mm(STAR_POINT_RADIUS), mm(STAR_POINT_RADIUS)];
    for view in [TOP, SIDE] {
        fill(
            pixmap,
            &box_outline(&view, &Point3::from(peg.translation.vector), axes, handle_half),
            &paint(110, 110, 110),
        );
        fill(pixmap, &box_outline(&view, &tip_centre, axes, tip_half), &paint(230, 130, 30));
    }
}

fn draw_star_inset(pixmap: &mut Pixmap, cell: &Cell) {
    let (cx, cy, s) = (930.0f32, 60.0f32, 3.0f32);
    let hole = star_outline(STAR_POINT_RADIUS + 1.0, STAR_VALLEY_RADIUS + 1.0);
    polyline(pixmap, &hole.map(|(y, z)| (cx + s * y, cy - s * z)), true, &paint(120, 120, 120), 2.0);
    let roll = sim_target::truth::roll(&cell.peg_pose()) as f32;
    let (sin, cos) = roll.sin_cos();
    let star = star_outline(STAR_POINT_RADIUS, STAR_VALLEY_RADIUS).map(|(y, z)| {
        let (y, z) = (y * cos - z * sin, y * sin + z * cos);
        (cx + s * y, cy - s * z)
    });
    fill(pixmap, &star, &paint(230, 130, 30));
}

fn draw_force(pixmap: &mut Pixmap, cell: &Cell) {
    let wrench = cell.wrench();
    let f = cell.sensor_pose().rotation * Vector3::from(wrench.force);
    let from = Point3::from(cell.pinch_pose().translation.vector);
    let to = from + f * 0.005;
    let red = paint(220, 30, 30);
    for view in [TOP, SIDE] {
        polyline(pixmap, &[view.map(&from), view.map(&to)], false, &red, 3.0);
        let (x, y) = view.map(&to);
        if let Some(rect) = Rect::from_xywh(x - 3.0, y - 3.0, 6.0, 6.0) {
            pixmap.fill_rect(rect, &red, Transform::identity(), None);
        }
    }
}

/// Draws the cell as it is now.
pub fn draw(cell: &Cell) -> Option<Pixmap> {
    let mut pixmap = Pixmap::new(WIDTH, HEIGHT)?;
    pixmap.fill(Color::WHITE);
    draw_scenery(&mut pixmap, cell);
    draw_peg(&mut pixmap, cell);
    draw_arm(&mut pixmap, cell);
    draw_force(&mut pixmap, cell);
    draw_star_inset(&mut pixmap, cell);
    if let Some(divider) = Rect::from_xywh(WIDTH as f32 / 2.0, 0.0, 1.0, HEIGHT as f32) {
        pixmap.fill_rect(divider, &paint(0, 0, 0), Transform::identity(), None);
    }
    Some(pixmap)
}

impl FrameWriter {
    /// Frames into `dir`, one every `every` ticks.
    pub fn new(dir: PathBuf, every: u32) -> Self {
        Self { dir, every: every.max(1), episode: 1, tick: 0, failed: false }
    }

    /// Called after every tick of an episode.
    pub fn tick(&mut self, cell: &Cell, report: &TickReport) {
        if self.tick.is_multiple_of(self.every) && !self.failed {
            let written = draw(cell).ok_or("could not allocate the picture".to_owned()).and_then(|p| {
                std::fs::create_dir_all(&self.dir).map_err(|e| e.to_string())?;
                let file = self.dir.join(format!("episode-{:04}-tick-{:04}.png", self.episode, self.tick));
                p.save_png(&file).map_err(|e| e.to_string())
            });
            if let Err(e) = written {
                eprintln!("peg: frames stopped: {e}");
                self.failed = true;
            }
        }
        self.tick += 1;
        if report.output.end.is_some() {
            self.episode += 1;
            self.tick = 0;
        }
    }
}
