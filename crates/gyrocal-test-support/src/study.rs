//! The command line of the study examples: `--name value` options, each with a default.

use std::str::FromStr;

/// The options given to a study (`--name value` pairs).
#[derive(Debug)]
pub struct StudyArgs {
    usage: String,
    values: Vec<(String, String)>,
}

impl StudyArgs {
    /// The process's arguments; `known` names the options (without `--`). Exits with `usage`
    /// on `--help`, an unknown option or one without a value.
    pub fn from_env(usage: &str, known: &[&str]) -> StudyArgs {
        match Self::parse(std::env::args().skip(1), known) {
            Ok(values) => StudyArgs {
                usage: usage.to_owned(),
                values,
            },
            Err(e) => {
                let help = e.is_empty();
                if !help {
                    eprintln!("error: {e}");
                }
                eprintln!("{usage}");
                std::process::exit(if help { 0 } else { 2 });
            }
        }
    }

    /// `--name value` pairs from `args`; an empty error for `--help`.
    fn parse(
        mut args: impl Iterator<Item = String>,
        known: &[&str],
    ) -> Result<Vec<(String, String)>, String> {
        let mut values = Vec::new();
        while let Some(a) = args.next() {
            if a == "--help" || a == "-h" {
                return Err(String::new());
            }
            let name = a
                .strip_prefix("--")
                .filter(|n| known.contains(n))
                .ok_or_else(|| format!("unknown argument {a}"))?;
            let value = args.next().ok_or_else(|| format!("{a} needs a value"))?;
            values.push((name.to_owned(), value));
        }
        Ok(values)
    }

    /// The value of `--name` (the last one given), or `default`. Exits with the usage when it
    /// does not parse.
    pub fn get<T: FromStr>(&self, name: &str, default: T) -> T {
        self.get_opt(name).unwrap_or(default)
    }

    /// The value of `--name` (the last one given), if given. Exits with the usage when it
    /// does not parse.
    pub fn get_opt<T: FromStr>(&self, name: &str) -> Option<T> {
        let (_, v) = self.values.iter().rev().find(|(n, _)| n == name)?;
        Some(v.parse().unwrap_or_else(|_| {
            eprintln!("error: --{name}: cannot read {v:?}\n{}", self.usage);
            std::process::exit(2);
        }))
    }
}

/// `f(r)` for every run `r` in `0..runs`, on the cores' pool, in run order whoever ran them
/// (each run seeds itself from `r`, so the results do not depend on the threads).
pub fn in_parallel<T: Send>(runs: usize, f: impl Fn(usize) -> T + Sync + Send) -> Vec<T> {
    use rayon::prelude::*;
    (0..runs).into_par_iter().map(f).collect()
}

#[cfg(feature = "sim")]
impl StudyArgs {
    /// The gyro grade of `--grade` (`default` when absent). Exits with the usage for an
    /// unknown one.
    pub fn grade(&self, default: gyrocal_sim::GyroGrade) -> gyrocal_sim::GyroGrade {
        use gyrocal_sim::GyroGrade;
        let name = self.get("grade", default.name().to_string());
        [
            GyroGrade::Consumer,
            GyroGrade::Tactical,
            GyroGrade::Navigation,
        ]
        .into_iter()
        .find(|g| g.name() == name)
        .unwrap_or_else(|| {
            eprintln!("error: --grade: unknown grade {name}\n{}", self.usage);
            std::process::exit(2);
        })
    }
}

#[cfg(test)]
mod tests {
    use super::StudyArgs;

    #[test]
    fn options_parse_and_unknown_ones_are_refused() {
        let args = |v: &[&str]| {
            v.iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .into_iter()
        };
        let v = StudyArgs::parse(
            args(&["--runs", "3", "--seconds", "60"]),
            &["runs", "seconds"],
        )
        .unwrap();
        let a = StudyArgs {
            usage: String::new(),
            values: v,
        };
        assert_eq!(a.get("runs", 1usize), 3);
        assert_eq!(a.get("seconds", 1.0), 60.0);
        assert_eq!(a.get("grade", "tactical".to_string()), "tactical");
        assert!(StudyArgs::parse(args(&["--rums", "3"]), &["runs"]).is_err());
        assert!(StudyArgs::parse(args(&["--runs"]), &["runs"]).is_err());
        assert_eq!(
            StudyArgs::parse(args(&["--help"]), &["runs"]),
            Err(String::new())
        );
    }
}
