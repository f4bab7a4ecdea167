//! How the training loops show their progress. With feature `progress-bar`
//! (enabled by the `ndap` tool, crate `ndap-tools`) it is an indicatif bar;
//! without it a plain line on stderr every tenth of the run, so ndapd, which
//! links this crate for inference only, does not link indicatif.

/// A progress display for `total` steps, or a hidden one.
pub(crate) struct Progress {
    #[cfg(feature = "progress-bar")]
    bar: indicatif::ProgressBar,
    #[cfg(not(feature = "progress-bar"))]
    plain: Option<plain::Lines>,
}

impl Progress {
    /// `template` is an indicatif template (`{prefix}`, `{pos}`, `{len}`,
    /// `{msg}`, bars and clocks); the plain display prints the prefix, the
    /// position and the message.
    pub(crate) fn new(total: usize, show: bool, template: &str, prefix: &str) -> Self {
        #[cfg(feature = "progress-bar")]
        {
            if !show {
                return Self {
                    bar: indicatif::ProgressBar::hidden(),
                };
            }
            let bar = indicatif::ProgressBar::new(total as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(template).expect("valid template"),
            );
            bar.set_prefix(prefix.to_string());
            Self { bar }
        }
        #[cfg(not(feature = "progress-bar"))]
        {
            let _ = template;
            Self {
                plain: show.then(|| plain::Lines::new(total, prefix)),
            }
        }
    }

    /// One step done.
    pub(crate) fn inc(&self) {
        #[cfg(feature = "progress-bar")]
        self.bar.inc(1);
        #[cfg(not(feature = "progress-bar"))]
        if let Some(p) = &self.plain {
            p.inc();
        }
    }

    /// The text shown after the position (the loss).
    pub(crate) fn set_message(&self, msg: String) {
        #[cfg(feature = "progress-bar")]
        self.bar.set_message(msg);
        #[cfg(not(feature = "progress-bar"))]
        if let Some(p) = &self.plain {
            p.set_message(msg);
        }
    }

    /// The run is over.
    pub(crate) fn finish(&self) {
        #[cfg(feature = "progress-bar")]
        self.bar.finish();
    }
}

#[cfg(not(feature = "progress-bar"))]
mod plain {
    use std::cell::{Cell, RefCell};

    /// A line on stderr at every tenth of the run, and at its end.
    pub(super) struct Lines {
        total: usize,
        prefix: String,
        pos: Cell<usize>,
        msg: RefCell<String>,
    }

    impl Lines {
        pub(super) fn new(total: usize, prefix: &str) -> Self {
            Self {
                total,
                prefix: prefix.to_string(),
                pos: Cell::new(0),
                msg: RefCell::new(String::new()),
            }
        }

        pub(super) fn inc(&self) {
            let pos = self.pos.get() + 1;
            self.pos.set(pos);
            let every = self.total.div_ceil(10).max(1);
            if pos.is_multiple_of(every) || pos == self.total {
                eprintln!("{} {pos}/{} {}", self.prefix, self.total, self.msg.borrow());
            }
        }

        pub(super) fn set_message(&self, msg: String) {
            *self.msg.borrow_mut() = msg;
        }
    }
}
