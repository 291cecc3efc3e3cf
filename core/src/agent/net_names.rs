//! The names nets travel under in a [`ParamSet`](super::ParamSet) and in checkpoints. An actor
//! loads the three acting nets by these names, in Rust ([`build_policy`](super::build_policy))
//! and in Python (`hec_gym.policy`, which imports them from `hec_gym/net_names.py`, generated
//! from this file by [`python_module`]); the value nets are the learners' own.

/// The intra-option policies π_φ (every algorithm).
pub const POLICY: &str = "policy";
/// The option values π_Ω acts on (algorithms with options).
pub const OPTION_VALUE: &str = "option_value";
/// The terminations β_η (algorithms with options).
pub const TERMINATION: &str = "termination";
/// OptionEM's, GEM's, TD3's and continuous option-critic's twin action values M_θ^i.
pub const THETA: [&str; 2] = ["theta1", "theta2"];
/// The twin option values M_α^i.
pub const ALPHA: [&str; 2] = ["alpha1", "alpha2"];
/// Actor-critic's state value.
pub const VALUE: &str = "value";
/// Option-critic's intra-option action value Q_U (discrete actions).
pub const Q_U: &str = "q_u";
/// Option-critic's option value Q_Ω (discrete actions).
pub const Q_OMEGA: &str = "q_omega";

/// Where the generated Python module sits, from the repository's root.
pub const PYTHON_PATH: &str = "actor/python/hec_gym/net_names.py";

/// The Python package's `hec_gym/net_names.py`: every name above as a module constant (the
/// twins as tuples). The repository's copy is checked against this by a test; with
/// `HEC_WRITE_GENERATED=1` that test rewrites it.
pub fn python_module() -> String {
    let one = [
        (
            "POLICY",
            POLICY,
            "The intra-option policies (every algorithm).",
        ),
        (
            "OPTION_VALUE",
            OPTION_VALUE,
            "The option values pi_Omega acts on (algorithms with options).",
        ),
        (
            "TERMINATION",
            TERMINATION,
            "The terminations beta (algorithms with options).",
        ),
        ("VALUE", VALUE, "Actor-critic's state value."),
        ("Q_U", Q_U, "Option-critic's intra-option action value Q_U."),
        ("Q_OMEGA", Q_OMEGA, "Option-critic's option value Q_Omega."),
    ];
    let twins = [
        ("THETA", THETA, "The twin action values M_theta^i."),
        ("ALPHA", ALPHA, "The twin option values M_alpha^i."),
    ];
    let mut out = String::from(
        "\"\"\"The names nets travel under in a parameter set, as hec's learners write them.\n\n\
         Generated from core/src/agent/net_names.rs (`net_names::python_module`); do not edit:\n\
         `HEC_WRITE_GENERATED=1 cargo test -p hec-core net_names` rewrites it.\n\"\"\"\n\n",
    );
    for (name, value, doc) in one {
        out.push_str(&format!("#: {doc}\n{name} = \"{value}\"\n"));
    }
    for (name, [a, b], doc) in twins {
        out.push_str(&format!("#: {doc}\n{name} = (\"{a}\", \"{b}\")\n"));
    }
    out.push_str("#: The nets an actor loads, in the order it stacks them.\n");
    out.push_str("ACTING = (POLICY, OPTION_VALUE, TERMINATION)\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The Python package's copy is what [`python_module`] writes now.
    #[test]
    fn the_python_packages_net_names_are_generated_from_these() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .join(PYTHON_PATH);
        let want = python_module();
        if std::env::var_os("HEC_WRITE_GENERATED").is_some() {
            std::fs::write(&path, &want).unwrap();
        }
        let have =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(
            have == want,
            "{} is stale: run `HEC_WRITE_GENERATED=1 cargo test -p hec-core net_names`",
            path.display()
        );
    }

    #[test]
    fn every_name_is_distinct() {
        let mut all = vec![POLICY, OPTION_VALUE, TERMINATION, VALUE, Q_U, Q_OMEGA];
        all.extend(THETA);
        all.extend(ALPHA);
        let n = all.len();
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len(), n);
    }
}
