//! Episodes for the Rerun viewer (`peg run --rerun FILE`, `peg eval --rerun FILE`).
//!
//! Every episode becomes its own recording in one `.rrd` file (application `peg_cell`,
//! recording `episode-NNNNNN`), on a `tick` timeline with one frame per observation:
//!
//! - `world`: the cell in metres, z up. Static meshes of the table, basket and socket
//!   (`world/table`, `world/basket`, `world/socket`), and the moving parts, each with its mesh
//!   logged once and its pose every tick: the arm's link bodies under `world/arm/<URDF link>`,
//!   `world/gripper/palm`, `world/gripper/finger_left` and `finger_right`, and `world/peg`. The
//!   meshes are the cell's collision shapes, so the viewer shows what collides.
//! - `world/wrist_force`: the wrist sensor's force as an arrow from the sensor frame, 5 mm per N.
//! - `action/<component>`: the action applied, as sent by the policy (`vx`, `vy`, `vz` in m/s,
//!   `yaw_rate` in rad/s, `fingers` in rad/s).
//! - `reward/<task>`: every task's reward, in [0, 1].
//! - `episode/log`: the episode's request at its first tick, its end reason at its last.
//!
//! The poses are what the robot reported (joint angles, finger angle, the tracked peg), so a log of
//! the real cell would look the same. The file is written through the Rerun SDK (`re_sdk`, the
//! logging half of the `rerun` crate, without its viewer, server and importers).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use nalgebra::{Isometry3, Vector3};
use re_sdk::blueprint::{Blueprint, Horizontal, Spatial3DView, TextLogView, TimeSeriesView, Vertical};
use re_sdk::sink::{FileSink, LogSink, SinkFlushError};
use re_sdk::{RecordingStream, RecordingStreamBuilder};
use re_sdk_types::archetypes::{Arrows3D, Mesh3D, Scalars, TextLog, Transform3D, ViewCoordinates};
use re_sdk_types::components::Color;
use re_sdk_types::datatypes::{Quaternion, Rgba32};
use sim_target::arm::ArmModel;
use sim_target::scene::{Part, PartMesh, PartPoses, Scenery, meshes};
use sim_target::{Cell, CellConfig};

use crate::Error;
use crate::policy::EpisodeOutcome;
use crate::pose::isometry;
use crate::report::reason_name;
use crate::rewards::Task;

/// The application id every episode's recording carries.
pub const APPLICATION: &str = "peg_cell";
/// The timeline: the episode's control tick.
pub const TIMELINE: &str = "tick";
/// Length of the wrist-force arrow per newton, m.
const FORCE_ARROW_PER_NEWTON: f32 = 0.005;
/// The action's components, as named under `action/`.
const ACTION_NAMES: [&str; 5] = ["vx", "vy", "vz", "yaw_rate", "fingers"];
/// How long to wait for an episode to reach the file.
const FLUSH_TIMEOUT: Duration = Duration::from_secs(60);

/// Many recordings into one file: the episodes' streams share one file sink.
struct SharedFile(Arc<FileSink>);

impl LogSink for SharedFile {
    fn send(&self, msg: re_sdk::log::LogMsg) {
        self.0.send(msg);
    }

    fn flush_blocking(&self, timeout: Duration) -> Result<(), SinkFlushError> {
        LogSink::flush_blocking(self.0.as_ref(), timeout)
    }
}

/// A part as the viewer shows it.
struct PartEntity {
    path: String,
    color: Rgba32,
    mesh: PartMesh,
}

/// Writes episodes into one `.rrd` file. A run goes on when writing fails: the first failure
/// stops the recording and [`finish`](Self::finish) reports it.
pub struct RerunWriter {
    path: PathBuf,
    file: Arc<FileSink>,
    model: ArmModel,
    parts: Vec<PartEntity>,
    written: u32,
    failed: Option<Error>,
}

/// The viewer's layout: the cell in 3-D beside the rewards, the action and the episode's log. The
/// 3-D view leaves out the 3 m table (its top is the grid's plane), so that it frames the arm, the
/// basket and the socket; the table is one click away in the view's contents.
fn layout() -> Blueprint {
    Blueprint::new(
        Horizontal::new([
            Spatial3DView::new("cell").with_origin("/world").with_contents(["+ /world/**", "- /world/table"]).into(),
            Vertical::new([
                TimeSeriesView::new("rewards").with_origin("/reward").into(),
                TimeSeriesView::new("action").with_origin("/action").into(),
                TextLogView::new("episode").with_origin("/episode").into(),
            ])
            .into(),
        ])
        .with_column_shares([2.0, 1.0]),
    )
}

impl PartEntity {
    /// The part's entity path and colour.
    fn new(mesh: PartMesh, model: &ArmModel) -> Self {
        let (path, [r, g, b]) = match mesh.part {
            Part::Scenery(Scenery::Table) => ("world/table".into(), [215, 205, 190]),
            Part::Scenery(Scenery::Basket) => ("world/basket".into(), [150, 150, 150]),
            Part::Scenery(Scenery::Socket) => ("world/socket".into(), [160, 170, 200]),
            Part::Link(i) => {
                let name = model.links.get(i).map_or_else(|| format!("link_{i}"), |l| l.name.clone());
                (format!("world/arm/{name}"), [200, 40, 40])
            }
            Part::Palm => ("world/gripper/palm".into(), [60, 60, 70]),
            Part::Finger(0) => ("world/gripper/finger_left".into(), [40, 120, 40]),
            Part::Finger(_) => ("world/gripper/finger_right".into(), [40, 120, 40]),
            Part::Peg => ("world/peg".into(), [230, 130, 30]),
        };
        Self { path, color: Rgba32::from_rgb(r, g, b), mesh }
    }

    fn moves(&self) -> bool {
        !matches!(self.mesh.part, Part::Scenery(_))
    }
}

fn transform(pose: &Isometry3<f64>) -> Transform3D {
    let t = pose.translation.vector.map(|v| v as f32);
    let q = pose.rotation.quaternion().coords.map(|v| v as f32);
    Transform3D::from_translation_rotation([t.x, t.y, t.z], Quaternion::from_xyzw([q.x, q.y, q.z, q.w]))
}

impl RerunWriter {
    /// Creates (or replaces) `path` for episodes of a cell built from `cell`.
    pub fn create(path: &Path, cell: &CellConfig) -> Result<Self, Error> {
        let bad = |message: String| Error::Format { path: path.display().to_string(), message };
        if path.is_dir() {
            return Err(bad("is a directory, not a file for the Rerun recording".into()));
        }
        // Fail here, naming the file, rather than in the sink's writer thread.
        std::fs::File::create(path).map_err(|e| Error::file(path, e))?;
        let file = FileSink::new(path).map_err(|e| bad(e.to_string()))?;
        let scene = Cell::new(cell.clone())?;
        let model = scene.arm_model().clone();
        let parts = meshes(&scene).into_iter().map(|m| PartEntity::new(m, &model)).collect();
        Ok(Self { path: path.to_owned(), file: Arc::new(file), model, parts, written: 0, failed: None })
    }

    /// An error about the file.
    fn error(&self, message: impl std::fmt::Display) -> Error {
        Error::Format { path: self.path.display().to_string(), message: message.to_string() }
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The episode's recording; the file's first also carries the layout, which the viewer
    /// applies to every recording of the application.
    fn stream(&self, outcome: &EpisodeOutcome) -> Result<RecordingStream, Error> {
        let episode = outcome.start.tag.episode;
        let mut builder = RecordingStreamBuilder::new(APPLICATION)
            .recording_id(format!("episode-{episode:06}"))
            .recording_name(format!("episode {episode}"))
            .send_properties(true);
        if self.written == 0 {
            builder = builder.with_blueprint(layout());
        }
        builder.set_sinks(vec![Box::new(SharedFile(self.file.clone())) as Box<dyn LogSink>]).map_err(|e| self.error(e))
    }

    /// Appends one episode (run with `record` on, so that it has its steps) as its own
    /// recording, unless an earlier one failed.
    pub fn add(&mut self, outcome: &EpisodeOutcome) {
        if self.failed.is_none() {
            match self.write(outcome) {
                Ok(()) => self.written += 1,
                Err(e) => self.failed = Some(e),
            }
        }
    }

    fn write(&self, outcome: &EpisodeOutcome) -> Result<(), Error> {
        let rec = self.stream(outcome)?;
        let failed = |e: re_sdk::RecordingStreamError| self.error(e);
        rec.log_static("world", &ViewCoordinates::RIGHT_HAND_Z_UP()).map_err(failed)?;
        for part in &self.parts {
            let mesh = Mesh3D::new(part.mesh.vertices.iter().copied())
                .with_triangle_indices(part.mesh.triangles.iter().copied())
                .with_albedo_factor(part.color);
            rec.log_static(part.path.as_str(), &mesh).map_err(failed)?;
        }
        let request = &outcome.request;
        for (n, step) in outcome.steps.iter().enumerate() {
            let tick = step.observation.tag.tick;
            rec.set_time_sequence(TIMELINE, i64::from(tick));
            let o = &step.observation.observation;
            let joints = o.joint_position.map(f64::from);
            let poses = PartPoses::new(&self.model, &joints, f64::from(o.finger_angle), isometry(&o.peg_pose));
            for part in self.parts.iter().filter(|p| p.moves()) {
                rec.log(part.path.as_str(), &transform(&poses.of(part.mesh.part))).map_err(failed)?;
            }
            // The palm sits on the sensor's frame.
            let sensor = poses.of(Part::Palm);
            let force = sensor.rotation * Vector3::from(o.wrist_force.map(f64::from));
            let origin = sensor.translation.vector.map(|v| v as f32);
            let arrow = force.map(|v| v as f32 * FORCE_ARROW_PER_NEWTON);
            rec.log(
                "world/wrist_force",
                &Arrows3D::from_vectors([[arrow.x, arrow.y, arrow.z]])
                    .with_origins([[origin.x, origin.y, origin.z]])
                    .with_colors([Color::from_rgb(220, 30, 30)]),
            )
            .map_err(failed)?;
            if let Some(action) = step.action {
                for (name, value) in ACTION_NAMES.iter().zip(action.to_array()) {
                    rec.log(format!("action/{name}"), &Scalars::single(f64::from(value))).map_err(failed)?;
                }
            }
            for (task, reward) in Task::ALL.iter().zip(step.rewards) {
                rec.log(format!("reward/{}", task.name()), &Scalars::single(reward)).map_err(failed)?;
            }
            if n == 0 {
                let text = format!(
                    "episode {}: seed {}, orientation {:?}",
                    outcome.start.tag.episode, request.seed, request.orientation
                );
                rec.log("episode/log", &TextLog::new(text)).map_err(failed)?;
            }
        }
        rec.set_time_sequence(TIMELINE, i64::from(outcome.end.tag.tick));
        let success = if outcome.success.succeeded() { "success" } else { "no success" };
        let text = format!("end: {} at tick {} ({success})", reason_name(outcome.end.reason), outcome.end.tag.tick);
        rec.log("episode/log", &TextLog::new(text)).map_err(failed)?;
        rec.flush_blocking().map_err(|e| self.error(format!("writing the episode: {e}")))
    }

    /// Finishes the file (its footer), reporting the first write that failed.
    pub fn finish(self) -> Result<(), Error> {
        if let Some(e) = self.failed {
            return Err(e);
        }
        LogSink::flush_blocking(self.file.as_ref(), FLUSH_TIMEOUT)
            .map_err(|e| self.error(format!("writing the recording: {e}")))?;
        drop(self.file);
        Ok(())
    }
}
