//! The loss log: `loss.csv` with a `step` column and one column per loss term, kept in step with
//! the checkpoint so a resumed run's log equals an uninterrupted run's.

use crate::TrainError;
use std::io::Write;
use std::path::{Path, PathBuf};

/// An open loss log.
#[derive(Debug)]
pub struct LossLog {
    path: PathBuf,
    columns: Vec<String>,
    rows: Vec<(u64, Vec<f64>)>,
    file: std::fs::File,
}

impl LossLog {
    /// Opens `path` for a run that starts after step `resume_from` (0 for a fresh run): rows of
    /// later steps (written after the last checkpoint) are dropped, the rest kept.
    pub fn open(path: &Path, columns: &[String], resume_from: u64) -> Result<Self, TrainError> {
        let mut rows = Vec::new();
        if resume_from > 0 {
            if let Ok(text) = std::fs::read_to_string(path) {
                rows = parse(&text, columns, path)?.into_iter().filter(|r| r.0 <= resume_from).collect();
            }
        }
        let mut text = format!("step,{}\n", columns.join(","));
        for (step, values) in &rows {
            text.push_str(&row_text(*step, values));
        }
        crate::checkpoint::write_output(path, text.as_bytes())?;
        let file = std::fs::OpenOptions::new().append(true).open(path).map_err(TrainError::io(path))?;
        Ok(Self { path: path.to_path_buf(), columns: columns.to_vec(), rows, file })
    }

    /// Appends one step.
    pub fn push(&mut self, step: u64, values: &[f64]) -> Result<(), TrainError> {
        self.file.write_all(row_text(step, values).as_bytes()).map_err(TrainError::io(&self.path))?;
        self.rows.push((step, values.to_vec()));
        Ok(())
    }

    /// Flushes to disk.
    pub fn sync(&mut self) -> Result<(), TrainError> {
        self.file.sync_data().map_err(TrainError::io(&self.path))
    }

    /// All rows so far.
    pub fn rows(&self) -> &[(u64, Vec<f64>)] {
        &self.rows
    }

    /// Draws the loss curves (one per column, log scale, smoothed over a window for readability)
    /// to `png`.
    pub fn plot(&self, title: &str, png: &Path) -> Result<(), TrainError> {
        let window = (self.rows.len() / 50).max(1);
        let series: Vec<(&str, Vec<(f64, f64)>)> = self
            .columns
            .iter()
            .enumerate()
            .map(|(c, name)| {
                let points = self
                    .rows
                    .chunks(window)
                    .map(|chunk| {
                        let mean = chunk.iter().map(|r| r.1[c]).sum::<f64>() / chunk.len() as f64;
                        (chunk.last().unwrap().0 as f64, mean)
                    })
                    .collect();
                (name.as_str(), points)
            })
            .collect();
        crate::plot::line_plot(title, &series, png)
    }
}

fn row_text(step: u64, values: &[f64]) -> String {
    let mut s = step.to_string();
    for v in values {
        s.push_str(&format!(",{v:.8e}"));
    }
    s.push('\n');
    s
}

/// Parses a loss log, checking its header against `columns`.
pub fn parse(text: &str, columns: &[String], path: &Path) -> Result<Vec<(u64, Vec<f64>)>, TrainError> {
    let bad = |line: usize, what: String| TrainError::Data(format!("{}:{line}: {what}", path.display()));
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    let expected = format!("step,{}", columns.join(","));
    if header != expected {
        return Err(bad(1, format!("header {header:?}, expected {expected:?}")));
    }
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != columns.len() + 1 {
            // A half-written last line of an interrupted run.
            continue;
        }
        let step = fields[0].parse().map_err(|_| bad(i + 2, format!("bad step {:?}", fields[0])))?;
        let values = fields[1..]
            .iter()
            .map(|f| f.parse::<f64>().map_err(|_| bad(i + 2, format!("bad value {f:?}"))))
            .collect::<Result<_, _>>()?;
        rows.push((step, values));
    }
    Ok(rows)
}
