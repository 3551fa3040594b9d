"""The network: the R(2+1)D video backbone (`.backbone`) and the driver with its explainers
(`.driving`: BEEF through any fusionlib fusion, and the baselines). Imports `..world` only."""
