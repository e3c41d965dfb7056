#!/bin/bash
# One plan under Slurm: every task of the allocation is a rank of one MPI job (rank
# 0 the master, the others relax strips of the field).  The plan's JSON is the job's
# output file.  Submit it from the folder that holds the map, with the project
# installed in the environment that sbatch passes on (its default, --export=ALL):
#
#   sbatch --ntasks 5 scripts/slurm/plan.sbatch MAP SX SY GX GY [harmonic-plan options]
#
# mpiexec, not srun: the mpich wheel's hydra reads the allocation (its Slurm resource
# manager) and starts its proxies with srun, so the job is the one a laptop runs, its
# lost-rank handling included (docs/deploy.md, "Slurm").
#SBATCH --job-name=spott-plan
#SBATCH --ntasks=3
#SBATCH --time=00:10:00
#SBATCH --output=spott-plan-%j.json
#SBATCH --error=spott-plan-%j.err
set -euo pipefail
if [ "$#" -lt 5 ]; then
    echo "plan.sbatch: error: give MAP SX SY GX GY [harmonic-plan options]" >&2
    exit 1
fi
map=$1 sx=$2 sy=$3 gx=$4 gy=$5
shift 5
exec mpiexec -n "${SLURM_NTASKS:-3}" harmonic-plan "$map" --start "$sx" "$sy" --goal "$gx" "$gy" "$@"
