//! `rankformer train --distributed`: the ranks of an `mpirun` job as a
//! [`Collective`](rankformer::train::Collective), through rsmpi over the system's MPI (built
//! with the cargo feature `mpi`; without it the flag says how to get it).

use rankformer::train::Collective;

/// The MPI world of this process (initialised once; finalised when dropped).
#[cfg(feature = "mpi")]
pub struct MpiGroup {
    world: mpi::topology::SimpleCommunicator,
    _universe: mpi::environment::Universe,
}

#[cfg(feature = "mpi")]
impl Collective for MpiGroup {
    fn rank(&self) -> usize {
        use mpi::traits::Communicator;
        self.world.rank() as usize
    }

    fn size(&self) -> usize {
        use mpi::traits::Communicator;
        self.world.size() as usize
    }

    fn sum_f32(&self, buf: &mut [f32]) {
        use mpi::collective::SystemOperation;
        use mpi::traits::CommunicatorCollectives;
        let send = buf.to_vec();
        self.world
            .all_reduce_into(&send[..], buf, SystemOperation::sum());
    }

    fn sum_f64(&self, buf: &mut [f64]) {
        use mpi::collective::SystemOperation;
        use mpi::traits::CommunicatorCollectives;
        let send = buf.to_vec();
        self.world
            .all_reduce_into(&send[..], buf, SystemOperation::sum());
    }
}

#[cfg(feature = "mpi")]
impl MpiGroup {
    /// Stops every rank of the job (MPI_Abort) after this rank printed why.
    pub fn abort(&self, code: i32) -> ! {
        use mpi::traits::Communicator;
        self.world.abort(code)
    }
}

/// Joins the MPI job this process was started in.
#[cfg(feature = "mpi")]
pub fn join() -> Result<MpiGroup, String> {
    let universe = mpi::initialize().ok_or("MPI was already initialised")?;
    let world = universe.world();
    Ok(MpiGroup {
        world,
        _universe: universe,
    })
}

/// Without the `mpi` feature there is no group to join.
#[cfg(not(feature = "mpi"))]
pub fn join() -> Result<NoMpi, String> {
    Err(
        "--distributed needs a binary built with MPI: install Open MPI (Debian: libopenmpi-dev \
         openmpi-bin libclang-dev), then `cargo build --release --features mpi` \
         (docs/distributed.md)"
            .into(),
    )
}

/// Stands in for the MPI group in builds without the `mpi` feature (never constructed).
#[cfg(not(feature = "mpi"))]
pub enum NoMpi {}

#[cfg(not(feature = "mpi"))]
impl Collective for NoMpi {
    fn rank(&self) -> usize {
        match *self {}
    }
    fn size(&self) -> usize {
        match *self {}
    }
    fn sum_f32(&self, _: &mut [f32]) {
        match *self {}
    }
    fn sum_f64(&self, _: &mut [f64]) {
        match *self {}
    }
}

#[cfg(not(feature = "mpi"))]
impl NoMpi {
    /// Never called (no value exists).
    pub fn abort(&self, _code: i32) -> ! {
        match *self {}
    }
}
