"""The distributed relaxation (the paper's PVM master/slave scheme, over MPI).

``roles`` dispatches a command between one process, the master and the slaves;
``master`` (rank 0) and ``round`` drive a relaxation, ``slave`` and
``level_block`` do it; ``config`` is the job's configuration, ``wire`` its tags,
commands and set-up messages, ``env`` the launcher's environment;
``decomposition`` says who owns which cells, ``halo`` moves ghost cells between
neighbours, ``guard`` bounds every wait, ``sentinel`` names a killed rank.
mpi4py is imported only when a job runs under mpiexec.
"""
