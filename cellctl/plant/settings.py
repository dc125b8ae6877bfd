"""The ``mqtt:`` and ``opcua:`` sections of ``cell.yaml``, validated.

Neither section imports its protocol library: a malformed section is one
line at ``cellctl config check`` (:func:`plant_sections`), before anything
connects.

>>> settings = MqttSettings(url="mqtt://broker.plant:1883", site="hall-2", cell="cell-4")
>>> settings.host, settings.port, settings.tls_enabled, settings.topic_root
('broker.plant', 1883, False, 'cellctl/hall-2/cell-4')
>>> plant_sections({"mqtt": {"url": "http://x", "site": "a", "cell": "b"}}, source="cell.yaml")
Traceback (most recent call last):
...
cellctl.errors.ConfigError: cell.yaml: mqtt.url: broker URL must be mqtt://HOST[:PORT] or mqtts://HOST[:PORT] (got 'http://x')
>>> plant_sections({"mqtt": {"url": "mqtt://x", "site": "a/b", "cell": "c"}}, source="cell.yaml")
Traceback (most recent call last):
...
cellctl.errors.ConfigError: cell.yaml: mqtt.site: must be 1-64 letters, digits, '-', '_' or '.' (a topic level: no '/', '+' or '#') (got 'a/b')
>>> check_password(hash_password("s3cret", iterations=1000), "s3cret")
True
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import os
import re
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlsplit

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from cellctl.config.loader import format_validation_error
from cellctl.errors import ConfigError

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_NAME_RULE = "must be 1-64 letters, digits, '-', '_' or '.' (a topic level: no '/', '+' or '#')"
MQTT_SCHEMES = {"mqtt": 1883, "mqtts": 8883}


def _topic_level(value: str) -> str:
    if not isinstance(value, str) or not _NAME.match(value):
        raise ValueError(_NAME_RULE)
    return value


def check_name(value: str, what: str) -> str:
    """A site or cell name (one topic level), else a ConfigError naming ``what``.

    >>> check_name("cell-1", "--cell-id")
    'cell-1'
    >>> check_name("a+b", "--cell-id")
    Traceback (most recent call last):
    ...
    cellctl.errors.ConfigError: --cell-id: must be 1-64 letters, digits, '-', '_' or '.' (a topic level: no '/', '+' or '#') (got 'a+b')
    """
    try:
        return _topic_level(value)
    except ValueError as err:
        raise ConfigError(f"{what}: {err} (got {value!r})") from None


class MqttTls(BaseModel):
    """TLS to the broker: the CA that signed it, optionally a client certificate."""

    model_config = ConfigDict(extra="forbid")
    ca_file: Path | None = None
    cert_file: Path | None = None
    key_file: Path | None = None

    @model_validator(mode="after")
    def _pair(self) -> "MqttTls":
        if (self.cert_file is None) != (self.key_file is None):
            raise ValueError("a client certificate needs both cert_file and key_file")
        return self


class BrokerLink(BaseModel):
    """How to reach an MQTT broker: URL, credentials, TLS."""

    model_config = ConfigDict(extra="forbid")
    url: str
    username: str | None = None
    password: str | None = None
    #: A file holding the password (first line), so that cell.yaml holds no secret.
    password_file: Path | None = None
    tls: MqttTls | None = None
    keepalive_s: int = Field(30, ge=5, le=3600)

    @field_validator("url")
    @classmethod
    def _url(cls, value: str) -> str:
        try:
            parts = urlsplit(value)
            port = parts.port
        except ValueError as err:
            raise ValueError(f"broker URL: {err}") from err
        if parts.scheme not in MQTT_SCHEMES or not parts.hostname or parts.path not in ("", "/") or parts.query:
            raise ValueError("broker URL must be mqtt://HOST[:PORT] or mqtts://HOST[:PORT]")
        if parts.username or parts.password:
            raise ValueError("give the credentials as username/password(_file), not in the URL")
        if port == 0:
            raise ValueError("broker URL: port 0")
        return value

    @model_validator(mode="after")
    def _credentials(self) -> "BrokerLink":
        if self.password is not None and self.password_file is not None:
            raise ValueError("give either password or password_file, not both")
        if (self.password is not None or self.password_file is not None) and self.username is None:
            raise ValueError("a password needs a username")
        return self

    @property
    def host(self) -> str:
        return str(urlsplit(self.url).hostname)

    @property
    def port(self) -> int:
        parts = urlsplit(self.url)
        return parts.port or MQTT_SCHEMES[parts.scheme]

    @property
    def tls_enabled(self) -> bool:
        return urlsplit(self.url).scheme == "mqtts" or self.tls is not None

    def read_password(self) -> str | None:
        """The password (from password_file when given); a ConfigError names an unreadable file."""
        if self.password_file is None:
            return self.password
        try:
            return self.password_file.read_text(encoding="utf-8").splitlines()[0]
        except (OSError, UnicodeDecodeError, IndexError) as err:
            raise ConfigError(f"mqtt.password_file: {self.password_file}: cannot read a password "
                              f"({getattr(err, 'strerror', None) or type(err).__name__})") from err


class MqttSettings(BrokerLink):
    """``mqtt:``: where the cell publishes its events (docs/plant.md)."""

    site: str
    cell: str
    #: Events the outbox keeps for a broker that is away (item events are refused beyond).
    outbox_limit: int = Field(100_000, ge=10, le=10_000_000)
    #: How often the retained state, counters and attention are refreshed (when changed).
    status_period_s: float = Field(1.0, ge=0.1, le=60)

    @field_validator("site", "cell")
    @classmethod
    def _names(cls, value: str) -> str:
        return _topic_level(value)

    @property
    def topic_root(self) -> str:
        return f"cellctl/{self.site}/{self.cell}"


Role = Literal["view", "operator", "maint"]


class OpcUaUser(BaseModel):
    """One OPC UA user: its role (as the socket API's groups) and password hash."""

    model_config = ConfigDict(extra="forbid")
    role: Role
    #: ``pbkdf2_sha256$ITERATIONS$SALT$HASH`` (:func:`hash_password`, ``cellctl plant hash-password``).
    password_hash: str

    @field_validator("password_hash")
    @classmethod
    def _hash(cls, value: str) -> str:
        if not _parse_hash(value):
            raise ValueError("password_hash must be pbkdf2_sha256$ITERATIONS$SALT$HASH "
                             "(make one with cellctl plant hash-password)")
        return value


SecurityPolicy = Literal["None", "Basic256Sha256_Sign", "Basic256Sha256_SignAndEncrypt"]


class OpcUaSettings(BaseModel):
    """``opcua:``: the cell's PackML server (docs/plant.md)."""

    model_config = ConfigDict(extra="forbid")
    endpoint: str = "opc.tcp://127.0.0.1:4840/cellctl/"
    security_policy: SecurityPolicy = "None"
    certificate: Path | None = None
    private_key: Path | None = None
    #: The PackML companion model (OPC 30050); docs/install.md says where a cell PC gets it.
    nodeset: Path = Path("/usr/share/cellctl/opcua/Opc.Ua.PackML.NodeSet2.xml")
    users: dict[str, OpcUaUser] = Field(default_factory=dict)
    #: How often the PackML variables follow the cell.
    update_period_s: float = Field(0.05, ge=0.01, le=0.1)
    #: The cell's name in the address space (the PackML object's browse name).
    cell: str = "cell"

    @field_validator("cell")
    @classmethod
    def _name(cls, value: str) -> str:
        return _topic_level(value)

    @field_validator("endpoint")
    @classmethod
    def _endpoint(cls, value: str) -> str:
        try:
            parts = urlsplit(value)
            port = parts.port
        except ValueError as err:
            raise ValueError(f"endpoint: {err}") from err
        if parts.scheme != "opc.tcp" or not parts.hostname or port is None:
            raise ValueError("endpoint must be opc.tcp://HOST:PORT[/PATH]")
        return value

    @model_validator(mode="after")
    def _security(self) -> "OpcUaSettings":
        if self.security_policy != "None" and (self.certificate is None or self.private_key is None):
            raise ValueError(f"security_policy {self.security_policy} needs certificate and private_key")
        return self

    @property
    def host(self) -> str:
        return str(urlsplit(self.endpoint).hostname)

    @property
    def port(self) -> int:
        return int(urlsplit(self.endpoint).port or 4840)


class PlantSections(BaseModel):
    """The two plant sections of a cell's configuration; the rest is ignored here."""

    model_config = ConfigDict(extra="ignore")
    mqtt: MqttSettings | None = None
    opcua: OpcUaSettings | None = None


def plant_sections(data: Any, *, source: str) -> PlantSections:
    """The ``mqtt:``/``opcua:`` sections of a parsed ``cell.yaml``; a ConfigError of one line."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level, got {type(data).__name__}")
    try:
        return PlantSections.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source, PlantSections)) from err


# -- passwords (PBKDF2-HMAC-SHA256, the format Django and passlib write) --------------

def hash_password(password: str, *, iterations: int = 200_000) -> str:
    salt = base64.b64encode(os.urandom(12)).decode()
    digest = hashlib.pbkdf2_hmac("sha256", password.encode(), salt.encode(), iterations)
    return f"pbkdf2_sha256${iterations}${salt}${base64.b64encode(digest).decode()}"


def _parse_hash(value: str) -> tuple[int, str, bytes] | None:
    parts = value.split("$") if isinstance(value, str) else []
    if len(parts) != 4 or parts[0] != "pbkdf2_sha256" or not parts[1].isdigit() or not 1 <= int(parts[1]) <= 10**7:
        return None
    try:
        return int(parts[1]), parts[2], base64.b64decode(parts[3], validate=True)
    except ValueError:
        return None


def check_password(stored: str, password: str) -> bool:
    parsed = _parse_hash(stored)
    if parsed is None or not isinstance(password, str):
        return False
    iterations, salt, digest = parsed
    return hmac.compare_digest(hashlib.pbkdf2_hmac("sha256", password.encode(), salt.encode(), iterations), digest)
