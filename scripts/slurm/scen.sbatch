#!/bin/bash
# A Moving AI scenario batch under Slurm: rank 0 hands the file's goals out to the
# other tasks, one field each, and gathers their records (docs/scenarios.md).  The
# records (JSON lines, then a summary line) are the job's output file:
#
#   sbatch --ntasks 9 scripts/slurm/scen.sbatch MAP SCEN [harmonic-plan options]
#
# With --format csv the table is the output file and the summary goes to the error file.
#SBATCH --job-name=spott-scen
#SBATCH --ntasks=3
#SBATCH --time=01:00:00
#SBATCH --output=spott-scen-%j.jsonl
#SBATCH --error=spott-scen-%j.err
set -euo pipefail
if [ "$#" -lt 2 ]; then
    echo "scen.sbatch: error: give MAP SCEN [harmonic-plan options]" >&2
    exit 1
fi
map=$1 scen=$2
shift 2
exec mpiexec -n "${SLURM_NTASKS:-3}" harmonic-plan "$map" --scen "$scen" "$@"
