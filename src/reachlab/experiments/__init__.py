"""The study: setups as data, trials on a process pool or Ray, figures and tables."""
