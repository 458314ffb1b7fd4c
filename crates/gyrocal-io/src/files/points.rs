//! Plain point files: one correspondence per line, `xw yw zw u v` (world mm, image pixels),
//! whitespace-separated, like Willson's `ncc_cd.dat`. Blank lines and lines starting with `#`
//! are ignored.

use std::path::{Path, PathBuf};

/// Errors reading a point file; each names the file and, where it applies, the line.
#[derive(Debug, thiserror::Error)]
pub enum PointFileError {
    /// The file could not be read.
    #[error("cannot read point file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A line does not have five numbers.
    #[error("{path}:{line}: expected 5 columns `xw yw zw u v`, found {found}")]
    Columns {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Columns found.
        found: usize,
    },
    /// A field is not a number.
    #[error("{path}:{line}: column {column} (`{name}`) is not a number: `{text}`")]
    Number {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// 1-based column.
        column: usize,
        /// Column name.
        name: &'static str,
        /// The offending text.
        text: String,
    },
    /// A field is NaN or infinite.
    #[error("{path}:{line}: column {column} (`{name}`) is not finite")]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// 1-based column.
        column: usize,
        /// Column name.
        name: &'static str,
    },
    /// No points at all.
    #[error("{path}: no points (expected lines of `xw yw zw u v`)")]
    Empty {
        /// The file.
        path: PathBuf,
    },
}

const NAMES: [&str; 5] = ["xw", "yw", "zw", "u", "v"];

/// Correspondences read from a point file, with the line each came from.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Points {
    /// World points (mm).
    pub world: Vec<[f64; 3]>,
    /// Image points (pixels).
    pub image: Vec<[f64; 2]>,
    /// 1-based source line of each point.
    pub lines: Vec<usize>,
}

/// Reads a point file.
pub fn read_point_file(path: &Path) -> Result<Points, PointFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| PointFileError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_points(&text, path)
}

/// Parses the text of a point file; `path` is used in messages only.
pub fn parse_points(text: &str, path: &Path) -> Result<Points, PointFileError> {
    let mut out = Points::default();
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let body = raw.split('#').next().unwrap_or("").trim();
        if body.is_empty() {
            continue;
        }
        let fields: Vec<&str> = body.split_whitespace().collect();
        if fields.len() != 5 {
            return Err(PointFileError::Columns {
                path: path.to_owned(),
                line,
                found: fields.len(),
            });
        }
        let mut v = [0.0; 5];
        for (c, f) in fields.iter().enumerate() {
            let x: f64 = f.parse().map_err(|_| PointFileError::Number {
                path: path.to_owned(),
                line,
                column: c + 1,
                name: NAMES[c],
                text: (*f).to_owned(),
            })?;
            if !x.is_finite() {
                return Err(PointFileError::NonFinite {
                    path: path.to_owned(),
                    line,
                    column: c + 1,
                    name: NAMES[c],
                });
            }
            v[c] = x;
        }
        out.world.push([v[0], v[1], v[2]]);
        out.image.push([v[3], v[4]]);
        out.lines.push(line);
    }
    if out.world.is_empty() {
        return Err(PointFileError::Empty {
            path: path.to_owned(),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_reports_lines() {
        let p = Path::new("t.dat");
        let pts = parse_points("# header\n1 2 3 4 5\n\n 6 7 8 9 10 # note\n", p).unwrap();
        assert_eq!(pts.world, vec![[1.0, 2.0, 3.0], [6.0, 7.0, 8.0]]);
        assert_eq!(pts.lines, vec![2, 4]);
        let e = parse_points("1 2 3 4\n", p).unwrap_err().to_string();
        assert_eq!(e, "t.dat:1: expected 5 columns `xw yw zw u v`, found 4");
        let e = parse_points("1 2 3 4 5\n1 2 x 4 5\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.dat:2: column 3 (`zw`)"), "{e}");
        let e = parse_points("1 2 3 nan 5\n", p).unwrap_err().to_string();
        assert!(e.contains("column 4 (`u`) is not finite"), "{e}");
        assert!(matches!(
            parse_points("# nothing\n", p),
            Err(PointFileError::Empty { .. })
        ));
    }

    #[test]
    fn reads_willson_data() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/willson-tsai/ncc_cd.dat");
        let pts = read_point_file(&path).unwrap();
        assert_eq!(pts.world.len(), 300);
        let e = read_point_file(Path::new("/nonexistent/x.dat"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/x.dat"));
    }
}
