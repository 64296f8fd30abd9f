//! `rssi-locator keys create|list|revoke`: the API keys in the session store
//! (the same `--database-url` as `serve`; it may run beside the server, which
//! looks every request's key up, so a new or revoked key counts at once).

use anyhow::Context as _;
use clap::{Subcommand, ValueEnum};

use crate::auth::{Role, generate_key};
use crate::service::time::{now_ms, rfc3339_utc};

#[derive(Debug, Clone, clap::Args)]
pub struct KeysArgs {
    #[command(subcommand)]
    pub command: KeysCommand,
    /// The store, as for `serve` [default: sqlite://<data dir>/rssi-locator.db].
    #[arg(long, env = "RSSI_LOCATOR_DATABASE_URL", global = true)]
    pub database_url: Option<String>,
    /// Directory of the default SQLite database.
    #[arg(
        long,
        env = "RSSI_LOCATOR_DATA_DIR",
        default_value = "./data",
        global = true
    )]
    pub data_dir: std::path::PathBuf,
}

#[derive(Debug, Clone, Subcommand)]
pub enum KeysCommand {
    /// Create a key for a tenant and print it (once: only its hash is stored).
    Create {
        /// The tenant the key acts for (1-128 characters of A-Z a-z 0-9 . _ : -).
        #[arg(long)]
        tenant: String,
        /// What the key may do within its tenant.
        #[arg(long, value_enum, default_value_t = RoleArg::Write)]
        role: RoleArg,
    },
    /// List every key (id, tenant, role, created, revoked); never the keys themselves.
    List,
    /// Revoke a key by its id (`key_…`, as `list` shows it).
    Revoke {
        /// The key's id.
        id: String,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RoleArg {
    /// Read sessions, legs and exports.
    Read,
    /// Also create sessions, post legs, import, locate, delete.
    Write,
    /// Also read `/metrics`.
    Admin,
}

impl From<RoleArg> for Role {
    fn from(r: RoleArg) -> Self {
        match r {
            RoleArg::Read => Self::Read,
            RoleArg::Write => Self::Write,
            RoleArg::Admin => Self::Admin,
        }
    }
}

pub fn run(args: &KeysArgs) -> anyhow::Result<()> {
    let url = super::resolve_database_url(args.database_url.as_deref(), &args.data_dir)?;
    if args.database_url.is_none() {
        std::fs::create_dir_all(&args.data_dir).with_context(|| {
            format!(
                "cannot create the data directory {}",
                args.data_dir.display()
            )
        })?;
    }
    let runtime = super::current_thread_runtime()?;
    runtime.block_on(async {
        let keys = crate::storage::open_keys(&url)
            .await
            .with_context(|| format!("cannot open the key store {}", super::redact(&url)))?;
        match &args.command {
            KeysCommand::Create { tenant, role } => {
                let (secret, record) =
                    generate_key(tenant, (*role).into(), now_ms()).map_err(anyhow::Error::msg)?;
                let id = record.id.clone();
                keys.create_key(record)
                    .await
                    .context("cannot store the key")?;
                println!("{secret}");
                eprintln!(
                    "key {id} for tenant {tenant} ({}) created; the line above is the key, shown only now. \
                     Send it as `Authorization: Bearer <key>`. A server started without keys requires them from its next start.",
                    Role::from(*role).as_str()
                );
            }
            KeysCommand::List => {
                let all = keys.list_keys().await.context("cannot read the keys")?;
                println!("id\ttenant\trole\tcreated\trevoked");
                for k in all {
                    println!(
                        "{}\t{}\t{}\t{}\t{}",
                        k.id,
                        k.tenant,
                        k.role.as_str(),
                        rfc3339_utc(k.created_at_ms),
                        k.revoked_at_ms.map_or_else(|| "-".to_owned(), rfc3339_utc)
                    );
                }
            }
            KeysCommand::Revoke { id } => {
                let revoked = keys
                    .revoke_key(id, now_ms())
                    .await
                    .context("cannot revoke the key")?;
                anyhow::ensure!(revoked, "there is no active key {id} (see `keys list`)");
                println!("key {id} revoked");
            }
        }
        Ok(())
    })
}
