// An independent OPC UA client (node-opcua) for the PackML server's tests.
// node packml_client.js ENDPOINT CELL [USER PASSWORD]
// Prints one JSON line: what it read and the status of a MachineState.Stop call.
const { OPCUAClient, AttributeIds, UserTokenType } = require("node-opcua");

async function main() {
  const [endpoint, cell, userName, password] = process.argv.slice(2);
  const client = OPCUAClient.create({ endpointMustExist: false, connectionStrategy: { maxRetry: 1, initialDelay: 100 } });
  await client.connect(endpoint);
  try {
    const identity = userName ? { type: UserTokenType.UserName, userName, password } : undefined;
    const session = await client.createSession(identity);
    try {
      const namespaces = await session.readNamespaceArray();
      const ns = namespaces.indexOf("urn:cellctl");
      const node = (path) => `ns=${ns};s=${cell}.${path}`;
      const read = async (path) => (await session.read({ nodeId: node(path), attributeId: AttributeIds.Value })).value.value;
      const counts = await read("Admin.ProdProcessedCount");
      const defective = await read("Admin.ProdDefectiveCount");
      const result = {
        packml_namespace: namespaces.indexOf("http://opcfoundation.org/UA/PackML/") > 0,
        state_current: await read("Status.StateCurrent"),
        unit_mode_current: await read("Status.UnitModeCurrent"),
        base_state: (await read("BaseStateMachine.CurrentState")).text,
        machine_state: (await read("BaseStateMachine.MachineState.CurrentState")).text,
        execute_state: (await read("BaseStateMachine.MachineState.ExecuteState.CurrentState")).text,
        processed: counts.map((c) => c.count ?? c.Count),
        defective: defective.map((c) => c.count ?? c.Count),
      };
      try {
        const call = await session.call({ objectId: node("BaseStateMachine.MachineState"),
                                          methodId: node("BaseStateMachine.MachineState.Stop"), inputArguments: [] });
        result.stop_call = call.statusCode.name;
      } catch (err) {
        result.stop_call = String(err.message || err).split("\n")[0];
      }
      console.log(JSON.stringify(result));
    } finally {
      await session.close();
    }
  } finally {
    await client.disconnect();
  }
}

main().catch((err) => { console.error(String(err.stack || err)); process.exit(1); });
