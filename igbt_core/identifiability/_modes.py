"""Names shared by the rank test and the study setting, in a module without sympy."""

INPUT_MODES = ("constant", "time_varying")  # how inputs are analysed (``inputs=``)
INITIAL_CONDITION_MODES = ("unknown", "known")  # or a list of the states whose x0 is known
