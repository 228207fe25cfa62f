//! What every call goes through: the generated client over one channel, behind the
//! interceptor that adds the bearer token ([`RawClient`], [`BearerToken`]).

use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use uav_env_proto::v1::uav_env_client::UavEnvClient;

use crate::error::{ClientError, Result};

/// Adds `authorization: Bearer <token>` to every call when a token is set.
#[derive(Clone, Default)]
pub struct BearerToken(Option<MetadataValue<Ascii>>);

impl std::fmt::Debug for BearerToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let state = if self.0.is_some() {
            "<redacted>"
        } else {
            "none"
        };
        write!(f, "BearerToken({state})")
    }
}

impl BearerToken {
    /// The interceptor for `token` (none for `None`).
    ///
    /// # Errors
    /// [`ClientError::InvalidOption`] if the token is not printable ASCII.
    pub fn new(token: Option<&str>) -> Result<Self> {
        token
            .map(|t| {
                let mut value: MetadataValue<Ascii> = format!("Bearer {}", t.trim())
                    .parse()
                    .map_err(|_| ClientError::InvalidOption {
                        option: "token",
                        reason: "must be printable ASCII".to_owned(),
                    })?;
                value.set_sensitive(true);
                Ok(value)
            })
            .transpose()
            .map(Self)
    }
}

impl Interceptor for BearerToken {
    fn call(
        &mut self,
        mut request: tonic::Request<()>,
    ) -> std::result::Result<tonic::Request<()>, tonic::Status> {
        if let Some(value) = &self.0 {
            request
                .metadata_mut()
                .insert("authorization", value.clone());
        }
        Ok(request)
    }
}

/// The generated client as this crate drives it: a channel behind the
/// bearer-token interceptor.
pub type RawClient = UavEnvClient<InterceptedService<Channel, BearerToken>>;
