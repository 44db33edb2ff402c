#!/bin/bash
# PBS / Torque template for a ccm-campaign run across nodes.
#
#   qsub jobs/pbs.sh                          # submit; resubmit to continue after a time-out
#
# Rank 0 is the master, the other ranks evaluate. On SIGTERM (qdel, or the
# wall-time limit on most sites) the master checkpoints and exits with code 3;
# resubmitting continues the campaign (--resume).

# ---- user edits here ---------------------------------------------------------
#PBS -N ccm-campaign
#PBS -A <myproject>
#PBS -q <queue>
#PBS -l select=2:ncpus=32:mpiprocs=32
#PBS -l walltime=12:00:00
#PBS -j oe
CONFIG=configs/paper2016-example1.yaml
VENV=$HOME/ccm-campaign/venv
# Install into it with `pip install -c requirements.lock -e .`: the versions of the documented
# digests (other versions agree to round-off, not always bit for bit).
WORKDIR=$HOME/ccm-campaign
# ------------------------------------------------------------------------------

set -u
cd "$WORKDIR"
source "$VENV/bin/activate"
export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
NP=$(wc -l < "$PBS_NODEFILE")

mpirun -n 1 ccm-campaign mpi-info   # which MPI library and launcher are in use
# MPICH; Open MPI: --hostfile. --lock-wait: the run lock of this job's previous submission on
# a failed node lapses with its lease (5 min by default, renewed at every checkpoint); this
# job waits for that and takes it over, saying so on stderr. A previous run that is still
# alive keeps its lock and this one exits with code 2 (docs/store.md, "Run lock").
mpirun -n "$NP" -f "$PBS_NODEFILE" ccm-campaign "$CONFIG" --resume --mpi --lock-wait 900
code=$?
[ $code -eq 3 ] || [ $code -eq 5 ] && echo "interrupted (3) or a rank lost (5), checkpointed: resubmit to continue"
exit $code
