//! The part flag of the data commands (`--part train|val|test`).

use clap::ValueEnum;
use trajdata::eth_ucy::Part;

/// A part of a split on the command line.
#[derive(Clone, Copy, ValueEnum)]
pub enum PartArg {
    /// The training part.
    Train,
    /// The validation part.
    Val,
    /// The test part.
    Test,
}

/// The trajdata part a command-line part names.
pub fn part(p: PartArg) -> Part {
    match p {
        PartArg::Train => Part::Train,
        PartArg::Val => Part::Val,
        PartArg::Test => Part::Test,
    }
}

#[cfg(test)]
mod tests {
    use trajdata::spec::DataSpec;

    /// The library's default is what the binary's data flags give when none is passed,
    /// so a command without data flags and `DataSpec::default()` read the same data.
    #[test]
    fn no_data_flag_gives_the_librarys_default_spec() {
        #[derive(clap::Parser)]
        struct Only {
            #[command(flatten)]
            data: DataSpec,
        }
        let parsed = <Only as clap::Parser>::parse_from(["rankformer"]).data;
        assert_eq!(parsed, DataSpec::default());
        let flagged = <Only as clap::Parser>::parse_from([
            "rankformer",
            "--split",
            "zara1",
            "--step",
            "0.25",
        ])
        .data;
        assert_ne!(flagged, DataSpec::default());
        assert_eq!(flagged.split.as_deref(), Some("zara1"));
        assert_eq!(flagged.step, 0.25);
    }
}
