"""The engines that serve every study kind through ``kinds.base`` only: sampling and sweeps, regression
checks, gradient tuning. Only the engines know about chunks, devices and files of a run."""
