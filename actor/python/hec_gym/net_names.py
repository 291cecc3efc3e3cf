"""The names nets travel under in a parameter set, as hec's learners write them.

Generated from core/src/agent/net_names.rs (`net_names::python_module`); do not edit:
`HEC_WRITE_GENERATED=1 cargo test -p hec-core net_names` rewrites it.
"""

#: The intra-option policies (every algorithm).
POLICY = "policy"
#: The option values pi_Omega acts on (algorithms with options).
OPTION_VALUE = "option_value"
#: The terminations beta (algorithms with options).
TERMINATION = "termination"
#: Actor-critic's state value.
VALUE = "value"
#: Option-critic's intra-option action value Q_U.
Q_U = "q_u"
#: Option-critic's option value Q_Omega.
Q_OMEGA = "q_omega"
#: The twin action values M_theta^i.
THETA = ("theta1", "theta2")
#: The twin option values M_alpha^i.
ALPHA = ("alpha1", "alpha2")
#: The nets an actor loads, in the order it stacks them.
ACTING = (POLICY, OPTION_VALUE, TERMINATION)
