//! An error as the one line `vcrd` prints for it.

/// The error and its causes in one line, `outer: inner: innermost`. A cause whose words its
/// outer error already printed (a thiserror message that embeds its source) is said once.
pub fn one_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let words = cause
            .to_string()
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(" ");
        if words.is_empty() || line.contains(&words) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&words);
    }
    line
}

#[cfg(test)]
mod tests {
    use super::one_line;

    #[derive(Debug, thiserror::Error)]
    #[error("the renderer: {0}")]
    struct Embeds(#[from] Inner);

    #[derive(Debug, thiserror::Error)]
    #[error("no GPU or software graphics\n adapter found")]
    struct Inner;

    #[test]
    fn a_cause_its_outer_error_already_says_is_said_once() {
        let e = anyhow::Error::from(Embeds(Inner)).context("the simulated cameras");
        assert_eq!(
            one_line(&e),
            "the simulated cameras: the renderer: no GPU or software graphics adapter found"
        );
    }

    #[test]
    fn causes_that_do_not_repeat_are_all_kept() {
        let e = anyhow::Error::from(Inner).context("reading vcr.toml");
        assert_eq!(
            one_line(&e),
            "reading vcr.toml: no GPU or software graphics adapter found"
        );
    }
}
