chi2: 0.16020461109629
llh: -1.91797937195749
simulation_files:
- _simulations.tsv
tol_chi2: 0.001
tol_llh: 0.001
tol_simulations: 0.001
