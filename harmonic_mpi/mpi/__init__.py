"""The distributed relaxation (the paper's PVM master/slave scheme, over MPI).

``decomposition`` says who owns which cells, ``halo`` moves ghost cells between
neighbours, ``guard`` bounds every wait, ``job`` runs the master and the slaves.
mpi4py is imported only here and only when a job runs under mpiexec.
"""
