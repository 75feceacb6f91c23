//! A node's ports on the bus: one subscriber per declared input, one
//! publisher per declared output, opened from its [`NodeDecl`].

use anyhow::Context;
use kestrel_bus::msg::{
    ActuatorCommand, AttitudeSetpoint, GpsFix, ImuSample, PlantTruth, PoseSample, PositionSetpoint,
    ProcessStatus,
};
use kestrel_bus::{Bus, Publisher, Subscriber, Topic, Waiter};
use kestrel_nodes::graph::{Batch, InputDecl, Mailbox, Need, NodeDecl, Port};

/// Topic suffix of the position setpoints guidance applied.
pub const APPLIED_SUFFIX: &str = "applied";

/// The bus ports of one node.
#[derive(Debug, Default)]
pub struct BusPorts {
    truth_in: Option<Subscriber<PlantTruth>>,
    imu_in: Option<Subscriber<ImuSample>>,
    pose_in: Option<Subscriber<PoseSample>>,
    setpoint_in: Option<Subscriber<AttitudeSetpoint>>,
    command_in: Option<Subscriber<ActuatorCommand>>,
    request_in: Option<Subscriber<PositionSetpoint>>,
    applied_in: Option<Subscriber<PositionSetpoint>>,
    land_in: Option<Subscriber<PositionSetpoint>>,
    status_in: Option<Subscriber<ProcessStatus>>,
    gps_in: Option<Subscriber<GpsFix>>,
    truth_out: Option<Publisher<PlantTruth>>,
    imu_out: Option<Publisher<ImuSample>>,
    pose_out: Option<Publisher<PoseSample>>,
    setpoint_out: Option<Publisher<AttitudeSetpoint>>,
    command_out: Option<Publisher<ActuatorCommand>>,
    request_out: Option<Publisher<PositionSetpoint>>,
    applied_out: Option<Publisher<PositionSetpoint>>,
    land_out: Option<Publisher<PositionSetpoint>>,
    status_out: Option<Publisher<ProcessStatus>>,
    gps_out: Option<Publisher<GpsFix>>,
}

fn sub<T: Topic>(bus: &Bus, port: Port, queue: usize) -> anyhow::Result<Subscriber<T>> {
    let s = if port == Port::PositionApplied {
        bus.subscriber_on_with_buffer::<T>(APPLIED_SUFFIX, queue)
    } else if port == Port::LandRequest {
        bus.subscriber_on::<T>(kestrel_nodes::guidance::LAND_REQUEST_TOPIC)
    } else if port == Port::PositionRequest {
        bus.subscriber::<T>()
    } else {
        bus.subscriber_with_buffer::<T>(queue)
    };
    s.with_context(|| format!("cannot subscribe to {}", T::NAME))
}

fn publ<T: Topic>(bus: &Bus, port: Port) -> anyhow::Result<Publisher<T>> {
    let p = if port == Port::PositionApplied {
        bus.publisher_on::<T>(APPLIED_SUFFIX)
    } else if port == Port::LandRequest {
        bus.publisher_on::<T>(kestrel_nodes::guidance::LAND_REQUEST_TOPIC)
    } else {
        bus.publisher::<T>()
    };
    p.with_context(|| format!("cannot publish on {}", T::NAME))
}

/// Receive into `batch` per `need` (Every: until the batch is full, the rest
/// stays queued for the next step; Latest: the newest).
fn fill_one<T: Topic + Copy + Default, const N: usize>(
    sub: &mut Option<Subscriber<T>>,
    need: Need,
    batch: &mut Batch<T, N>,
) -> anyhow::Result<()> {
    let Some(s) = sub.as_mut() else {
        return Ok(());
    };
    match need {
        Need::Every => {
            while batch.len() < Batch::<T, N>::CAPACITY {
                match s.receive()? {
                    Some(v) => batch.push(v),
                    None => break,
                }
            }
        }
        Need::Latest => {
            if let Some(v) = s.latest()? {
                batch.set_latest(v);
            }
        }
    }
    Ok(())
}

fn publish_all<T: Topic + Copy + Default, const N: usize>(
    p: &mut Option<Publisher<T>>,
    batch: &Batch<T, N>,
) -> anyhow::Result<()> {
    if let Some(p) = p.as_mut() {
        for v in batch.as_slice() {
            p.publish(v)?;
        }
    }
    Ok(())
}

impl BusPorts {
    /// Open the ports `decl` declares on `bus`.
    ///
    /// # Errors
    /// A port cannot be opened (the error names the topic).
    pub fn open(bus: &Bus, decl: &NodeDecl) -> anyhow::Result<Self> {
        let mut p = BusPorts::default();
        for InputDecl { port, queue, .. } in decl.inputs.iter().copied() {
            match port {
                Port::Truth => p.truth_in = Some(sub(bus, port, queue)?),
                Port::Imu => p.imu_in = Some(sub(bus, port, queue)?),
                Port::Pose => p.pose_in = Some(sub(bus, port, queue)?),
                Port::AttitudeSetpoint => p.setpoint_in = Some(sub(bus, port, queue)?),
                Port::Command => p.command_in = Some(sub(bus, port, queue)?),
                Port::PositionRequest => p.request_in = Some(sub(bus, port, queue)?),
                Port::PositionApplied => p.applied_in = Some(sub(bus, port, queue)?),
                Port::LandRequest => p.land_in = Some(sub(bus, port, queue)?),
                Port::Status => p.status_in = Some(sub(bus, port, queue)?),
                Port::Gps => p.gps_in = Some(sub(bus, port, queue)?),
            }
        }
        for port in decl.outputs.iter().copied() {
            match port {
                Port::Truth => p.truth_out = Some(publ(bus, port)?),
                Port::Imu => p.imu_out = Some(publ(bus, port)?),
                Port::Pose => p.pose_out = Some(publ(bus, port)?),
                Port::AttitudeSetpoint => p.setpoint_out = Some(publ(bus, port)?),
                Port::Command => p.command_out = Some(publ(bus, port)?),
                Port::PositionRequest => p.request_out = Some(publ(bus, port)?),
                Port::PositionApplied => p.applied_out = Some(publ(bus, port)?),
                Port::LandRequest => p.land_out = Some(publ(bus, port)?),
                Port::Status => p.status_out = Some(publ(bus, port)?),
                Port::Gps => p.gps_out = Some(publ(bus, port)?),
            }
        }
        Ok(p)
    }

    /// Fill `inbox` with every declared input except `skip` (the lockstep
    /// tick marker, delivered by the driver itself).
    ///
    /// # Errors
    /// A queue cannot be read.
    pub fn fill(
        &mut self,
        decl: &NodeDecl,
        skip: Option<Port>,
        inbox: &mut Mailbox,
    ) -> anyhow::Result<()> {
        for i in decl.inputs {
            if Some(i.port) != skip {
                self.fill_input(i, inbox)?;
            }
        }
        Ok(())
    }

    /// Read only `port` of `decl`'s inputs into `inbox` (its queue policy as
    /// [`fill`](Self::fill)); nothing if `decl` has no such input.
    ///
    /// # Errors
    /// The bus error of a failed receive.
    pub fn fill_only(
        &mut self,
        decl: &NodeDecl,
        port: Port,
        inbox: &mut Mailbox,
    ) -> anyhow::Result<()> {
        match decl.inputs.iter().find(|i| i.port == port) {
            Some(i) => self.fill_input(i, inbox),
            None => Ok(()),
        }
    }

    fn fill_input(&mut self, i: &InputDecl, inbox: &mut Mailbox) -> anyhow::Result<()> {
        match i.port {
            Port::Truth => fill_one(&mut self.truth_in, i.need, &mut inbox.truth),
            Port::Imu => fill_one(&mut self.imu_in, i.need, &mut inbox.imu),
            Port::Pose => fill_one(&mut self.pose_in, i.need, &mut inbox.pose),
            Port::AttitudeSetpoint => {
                fill_one(&mut self.setpoint_in, i.need, &mut inbox.attitude_setpoint)
            }
            Port::Command => fill_one(&mut self.command_in, i.need, &mut inbox.command),
            Port::PositionRequest => {
                fill_one(&mut self.request_in, i.need, &mut inbox.position_request)
            }
            Port::PositionApplied => {
                fill_one(&mut self.applied_in, i.need, &mut inbox.position_applied)
            }
            Port::LandRequest => fill_one(&mut self.land_in, i.need, &mut inbox.land_request),
            Port::Status => fill_one(&mut self.status_in, i.need, &mut inbox.status),
            Port::Gps => fill_one(&mut self.gps_in, i.need, &mut inbox.gps),
        }
    }

    /// Publish `out`'s samples of the declared outputs, in declaration order.
    ///
    /// # Errors
    /// A sample cannot be sent.
    pub fn publish(&mut self, decl: &NodeDecl, out: &Mailbox) -> anyhow::Result<()> {
        for port in decl.outputs {
            self.publish_port(*port, out)?;
        }
        Ok(())
    }

    /// Publish `out`'s samples of one port.
    ///
    /// # Errors
    /// A sample cannot be sent.
    pub fn publish_port(&mut self, port: Port, out: &Mailbox) -> anyhow::Result<()> {
        match port {
            Port::Truth => publish_all(&mut self.truth_out, &out.truth),
            Port::Imu => publish_all(&mut self.imu_out, &out.imu),
            Port::Pose => publish_all(&mut self.pose_out, &out.pose),
            Port::AttitudeSetpoint => publish_all(&mut self.setpoint_out, &out.attitude_setpoint),
            Port::Command => publish_all(&mut self.command_out, &out.command),
            Port::PositionRequest => publish_all(&mut self.request_out, &out.position_request),
            Port::PositionApplied => publish_all(&mut self.applied_out, &out.position_applied),
            Port::LandRequest => publish_all(&mut self.land_out, &out.land_request),
            Port::Status => publish_all(&mut self.status_out, &out.status),
            Port::Gps => publish_all(&mut self.gps_out, &out.gps),
        }
    }

    /// Attach the subscriber of `port` to `waiter` (the realtime trigger).
    ///
    /// # Errors
    /// `port` is not an input, or the waiter refuses it.
    pub fn attach(&self, waiter: &mut Waiter, port: Port) -> anyhow::Result<()> {
        match port {
            Port::Truth => attach(waiter, &self.truth_in),
            Port::Imu => attach(waiter, &self.imu_in),
            Port::Pose => attach(waiter, &self.pose_in),
            Port::AttitudeSetpoint => attach(waiter, &self.setpoint_in),
            Port::Command => attach(waiter, &self.command_in),
            Port::PositionRequest => attach(waiter, &self.request_in),
            Port::PositionApplied => attach(waiter, &self.applied_in),
            Port::LandRequest => attach(waiter, &self.land_in),
            Port::Status => attach(waiter, &self.status_in),
            Port::Gps => attach(waiter, &self.gps_in),
        }
    }

    /// Samples lost on input `port` (queue overflow), 0 if not an input.
    pub fn lost(&self, port: Port) -> u64 {
        match port {
            Port::Truth => lost(&self.truth_in),
            Port::Imu => lost(&self.imu_in),
            Port::Pose => lost(&self.pose_in),
            Port::AttitudeSetpoint => lost(&self.setpoint_in),
            Port::Command => lost(&self.command_in),
            Port::PositionRequest => lost(&self.request_in),
            Port::PositionApplied => lost(&self.applied_in),
            Port::LandRequest => lost(&self.land_in),
            Port::Status => lost(&self.status_in),
            Port::Gps => lost(&self.gps_in),
        }
    }

    /// The truth subscriber (lockstep marker of the stage after io's sensing).
    pub fn truth_in(&mut self) -> Option<&mut Subscriber<PlantTruth>> {
        self.truth_in.as_mut()
    }

    /// The command subscriber (io).
    pub fn command_in(&mut self) -> Option<&mut Subscriber<ActuatorCommand>> {
        self.command_in.as_mut()
    }

    /// The command publisher (attitude: the disarm command at exit).
    pub fn command_out(&mut self) -> Option<&mut Publisher<ActuatorCommand>> {
        self.command_out.as_mut()
    }
}

fn attach<T: Topic>(waiter: &mut Waiter, s: &Option<Subscriber<T>>) -> anyhow::Result<()> {
    let s = s
        .as_ref()
        .with_context(|| format!("{} is not an input of this node", T::NAME))?;
    waiter.attach(s)?;
    Ok(())
}

fn lost<T: Topic>(s: &Option<Subscriber<T>>) -> u64 {
    s.as_ref().map_or(0, |s| s.lost_samples())
}
