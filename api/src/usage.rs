//! The command-line error line of every rlflow binary (docs/contract.md: a
//! bad argument exits 2 with one line that names the bad value and what is
//! allowed). Plain text in, so this crate needs no argument parser: each
//! binary renders its parser's error and passes it here.

/// A parser's multi-line error as one line: its first paragraph (the error
/// and what is allowed) with its lines joined, then the usage in parentheses.
pub fn one_line(rendered: &str) -> String {
    let paragraphs: Vec<String> = rendered
        .split("\n\n")
        .map(|p| p.lines().map(str::trim).filter(|l| !l.is_empty()).collect::<Vec<_>>().join(" "))
        .filter(|p| !p.is_empty())
        .collect();
    let mut line = paragraphs.first().cloned().unwrap_or_else(|| "error: bad arguments".into());
    if let Some(usage) = paragraphs.iter().find_map(|p| p.strip_prefix("Usage: ")) {
        line.push_str(&format!(" (usage: {usage}; --help for more)"));
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clap_error_becomes_one_line_with_its_usage() {
        let clap = "error: invalid value '99' for '--lease-ttl-ms <MS>': 99 is not in 100..=604800000\n\n\
                    For more information, try '--help'.\n\nUsage: rlflow-server [OPTIONS]\n";
        let line = one_line(clap);
        assert!(!line.contains('\n'), "{line}");
        assert!(line.starts_with("error: invalid value '99'") && line.contains("100..=604800000"), "{line}");
        assert!(line.ends_with("(usage: rlflow-server [OPTIONS]; --help for more)"), "{line}");
        assert_eq!(one_line(""), "error: bad arguments");
    }
}
