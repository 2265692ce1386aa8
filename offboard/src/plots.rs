//! The paper's training figures from a run's `metrics.csv`: each task's episode return as a
//! moving mean over 50 episodes (`rewards.png`), and how often the scheduler chose each intention,
//! over the same window (`intentions.png`); and from its `updates.csv` (when it has rows) the
//! learner's own figures in `updates.png`: the critic's loss and mean Retrace target, the
//! temperatures, the E-step's KLs as a fraction of their bound, its weight on the replayed
//! actions, every M-step KL as a fraction of its bound, the KL multipliers, and the policy's
//! standard deviations.
//!
//! Text is drawn with DejaVu Sans from the system (Debian's fonts-dejavu-core), through plotters'
//! pure-Rust glyph rasteriser.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use crate::Error;
use crate::rewards::{TASKS, Task};

/// Episodes per moving-mean window.
pub const WINDOW: usize = 50;
/// Where the font is looked for.
const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// One episode of `metrics.csv`, as far as the plots need it.
#[derive(Debug, Clone, PartialEq)]
struct Row {
    intentions: Vec<usize>,
    returns: [f64; TASKS],
}

fn parse(path: &Path) -> Result<Vec<Row>, Error> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::file(path, e))?;
    let bad = |line: usize, what: &str| Error::Format {
        path: path.display().to_string(),
        message: format!("line {line}: {what}"),
    };
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() < 4 + TASKS {
            return Err(bad(i + 1, "too few fields"));
        }
        let intentions = fields[2]
            .split('+')
            .filter(|s| !s.is_empty())
            .map(|name| Task::ALL.iter().position(|t| t.name() == name).ok_or_else(|| bad(i + 1, "unknown intention")))
            .collect::<Result<Vec<_>, _>>()?;
        let mut returns = [0.0; TASKS];
        for (r, field) in returns.iter_mut().zip(&fields[4..4 + TASKS]) {
            *r = field.parse().map_err(|_| bad(i + 1, "a return is not a number"))?;
        }
        rows.push(Row { intentions, returns });
    }
    Ok(rows)
}

/// Means of `values` over trailing windows of up to [`WINDOW`] episodes.
fn moving_mean(values: &[f64]) -> Vec<(f64, f64)> {
    let mut sum = 0.0;
    (0..values.len())
        .map(|i| {
            sum += values[i];
            if i >= WINDOW {
                sum -= values[i - WINDOW];
            }
            ((i + 1) as f64, sum / (i + 1).min(WINDOW) as f64)
        })
        .collect()
}

fn font_ready() -> Result<(), Error> {
    static LOADED: OnceLock<Result<(), String>> = OnceLock::new();
    LOADED
        .get_or_init(|| {
            let bytes = std::fs::read(FONT).map_err(|e| format!("{FONT}: {e} (install fonts-dejavu-core)"))?;
            register_font("sans-serif", FontStyle::Normal, Box::leak(bytes.into_boxed_slice()))
                .map_err(|_| format!("{FONT} is not a usable TrueType font"))
        })
        .clone()
        .map_err(Error::Plot)
}

fn plot_error(e: impl std::fmt::Display) -> Error {
    Error::Plot(e.to_string())
}

/// A series of points and its legend.
type Series<'a> = (&'a str, Vec<(f64, f64)>);

/// One figure: a line per series, against the episode.
fn figure(path: &Path, title: &str, y_label: &str, series: &[Series]) -> Result<(), Error> {
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    chart(&root, title, "episode", y_label, series, 2)?;
    root.present().map_err(plot_error)
}

/// One chart on `area`: a line per series, `line_width` pixels wide, the x axis from 1 to the
/// last point's x.
fn chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    line_width: u32,
) -> Result<(), Error>
where
    DB::ErrorType: 'static,
{
    let last = series.iter().flat_map(|(_, s)| s.last().map(|p| p.0)).fold(1.0f64, f64::max);
    let finite = |v: f64| v.is_finite().then_some(v);
    let top =
        series.iter().flat_map(|(_, s)| s.iter().filter_map(|p| finite(p.1))).fold(0.0f64, f64::max).max(1e-6) * 1.05;
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(1.0..last.max(2.0), 0.0..top)
        .map_err(plot_error)?;
    chart.configure_mesh().x_desc(x_label).y_desc(y_label).draw().map_err(plot_error)?;
    for (i, (name, points)) in series.iter().enumerate() {
        let colour = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(points.iter().copied(), colour.stroke_width(line_width)))
            .map_err(plot_error)?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_error)?;
    Ok(())
}

/// Columns of a CSV file: each header name with its values.
type Columns = Vec<(String, Vec<f64>)>;

/// `updates.csv` as columns by name, or `None` while it has no rows.
fn update_columns(path: &Path) -> Result<Option<Columns>, Error> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(Error::Format { path: path.display().to_string(), message: e.to_string() }),
    };
    let mut lines = text.lines();
    let mut columns: Columns =
        lines.next().unwrap_or_default().split(',').map(|name| (name.to_string(), Vec::new())).collect();
    for (i, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != columns.len() {
            let message = format!("line {}: {} fields, the header has {}", i + 2, fields.len(), columns.len());
            return Err(Error::Format { path: path.display().to_string(), message });
        }
        for ((_, values), field) in columns.iter_mut().zip(fields) {
            values.push(field.parse().unwrap_or(f64::NAN));
        }
    }
    Ok(columns.first().is_some_and(|(_, v)| !v.is_empty()).then_some(columns))
}

/// Draws `updates.png` from the run's `updates.csv`; `None` when it has no rows yet.
fn plot_updates(run: &Path) -> Result<Option<PathBuf>, Error> {
    let Some(columns) = update_columns(&run.join(crate::updates::FILE))? else { return Ok(None) };
    let column = |name: &str| columns.iter().find(|(n, _)| n == name).map(|(_, v)| v.as_slice());
    let x = column("update").unwrap_or_default().to_vec();
    let against = |values: &[f64]| x.iter().copied().zip(values.iter().copied()).collect::<Vec<_>>();
    let named = |prefix: &str| -> Vec<Series> {
        columns.iter().filter(|(n, _)| n.starts_with(prefix)).map(|(n, v)| (&n[prefix.len()..], against(v))).collect()
    };
    // Each KL divided by its bound: 1 is the bound.
    let over_bound = |prefix: &str, bound: &str| -> Vec<Series> {
        let bound = column(bound).unwrap_or_default();
        columns
            .iter()
            .filter(|(n, _)| n.starts_with(prefix))
            .map(|(n, values)| {
                (n.as_str(), against(&values.iter().zip(bound).map(|(kl, b)| kl / b).collect::<Vec<_>>()))
            })
            .collect()
    };
    let e_step_kls = over_bound("kl_e_step_", "epsilon");
    let kls: Vec<Series> =
        [("kl_categorical_", "epsilon_categorical"), ("kl_mean_", "epsilon_mean"), ("kl_std_", "epsilon_std")]
            .into_iter()
            .flat_map(|(prefix, bound)| over_bound(prefix, bound))
            .collect();
    let loss = vec![("critic", against(column("critic_loss").unwrap_or_default()))];
    let target = vec![("mean", against(column("mean_target").unwrap_or_default()))];
    let panels = [
        ("Critic loss", "mean squared TD error", loss),
        ("Retrace targets", "mean over the batch and tasks", target),
        ("Temperatures", "η per task", named("temperature_")),
        ("E-step KLs", "KL / its bound", e_step_kls),
        ("Replayed actions' E-step weight", "share of a state's weight", named("taken_action_weight_")),
        ("M-step KLs", "KL / its bound", kls),
        ("KL multipliers", "α per constraint", named("alpha_")),
        ("Policy standard deviations", "σ per action dimension", named("policy_std_")),
    ];
    let path = run.join("updates.png");
    draw_panels(&path, &panels)?;
    Ok(Some(path))
}

/// Charts against the update, four rows of two, into one PNG.
fn draw_panels(path: &Path, panels: &[(&str, &str, Vec<Series>)]) -> Result<(), Error> {
    let root = BitMapBackend::new(path, (1600, 2000)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    for (area, (title, y_label, series)) in root.split_evenly((4, 2)).iter().zip(panels) {
        // One pixel wide: plotters joins thick lines with mitres, which at the sharp turns of
        // these spiky curves reach far past the point (below a loss of zero, into the next panel).
        chart(area, title, "update", y_label, series, 1)?;
    }
    root.present().map_err(plot_error)
}

/// Writes `rewards.png` and `intentions.png` beside the run's `metrics.csv`, and `updates.png`
/// once `updates.csv` has rows; returns their paths.
pub fn plot_run(run: &Path) -> Result<Vec<PathBuf>, Error> {
    let rows = parse(&run.join("metrics.csv"))?;
    if rows.is_empty() {
        return Err(Error::Usage(format!("{}: no episodes to plot yet", run.display())));
    }
    font_ready()?;
    let rewards: Vec<Series> = Task::ALL
        .iter()
        .map(|task| (task.name(), moving_mean(&rows.iter().map(|r| r.returns[task.index()]).collect::<Vec<_>>())))
        .collect();
    let rewards_path = run.join("rewards.png");
    figure(&rewards_path, "Reward per task", &format!("episode return (mean of {WINDOW})"), &rewards)?;
    let share = |task: usize| -> Vec<f64> {
        rows.iter()
            .map(|r| r.intentions.iter().filter(|&&t| t == task).count() as f64 / r.intentions.len().max(1) as f64)
            .collect()
    };
    let intentions: Vec<Series> =
        Task::ALL.iter().map(|task| (task.name(), moving_mean(&share(task.index())))).collect();
    let intentions_path = run.join("intentions.png");
    figure(&intentions_path, "Scheduler's intentions", &format!("share of segments (mean of {WINDOW})"), &intentions)?;
    let mut paths = vec![rewards_path, intentions_path];
    paths.extend(plot_updates(run)?);
    Ok(paths)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_mean_uses_the_trailing_window() {
        let values: Vec<f64> = (0..120).map(f64::from).collect();
        let m = moving_mean(&values);
        assert_eq!(m[0], (1.0, 0.0));
        assert_eq!(m[9].1, 4.5);
        // Episodes 71..=120 (values 70..=119).
        assert_eq!(m[119].1, 94.5);
    }

    #[test]
    fn a_run_is_plotted_and_bad_metrics_are_refused() {
        let dir = std::env::temp_dir().join(format!("peg-plots-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut csv = String::from(
            "episode,actor,intentions,success,reach,open,grasp,lift,push,align,insert,drops,pokes,updates,replay\n",
        );
        for e in 1..=80 {
            csv.push_str(&format!(
                "{e},0,reach+grasp+insert,0,{},{},0,0,0,0,{},0,0,0,0\n",
                e as f64 * 0.5,
                100.0,
                e / 40
            ));
        }
        std::fs::write(dir.join("metrics.csv"), &csv).unwrap();
        assert_eq!(plot_run(&dir).unwrap().len(), 2, "no updates.csv, no updates.png");
        let config = learner::LearnerConfig::sacx(2);
        let mut updates = crate::updates::header(&["reach", "insert"], 1);
        for u in 1..=30 {
            updates.push_str(&format!("\n{}", crate::updates::row(&crate::updates::example(u), &config)));
        }
        std::fs::write(dir.join("updates.csv"), &updates).unwrap();
        let pngs = plot_run(&dir).unwrap();
        assert_eq!(pngs.last().unwrap().file_name().unwrap(), "updates.png");
        for png in pngs {
            let bytes = std::fs::read(&png).unwrap();
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{} is not a PNG", png.display());
            assert!(bytes.len() > 10_000, "{} holds almost nothing", png.display());
        }
        std::fs::write(dir.join("updates.csv"), "update,critic_loss\n1,2,3\n").unwrap();
        assert!(matches!(plot_run(&dir), Err(Error::Format { .. })), "a row longer than the header");
        std::fs::write(dir.join("metrics.csv"), "header\n1,0,dance,0,1,2,3,4,5,6,7,0,0\n").unwrap();
        assert!(matches!(plot_run(&dir), Err(Error::Format { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
